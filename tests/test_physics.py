"""The physics of sim/: each test asserts a number the model must get right."""

from __future__ import annotations

import numpy as np
import pytest

from sim.engine import BACKENDS, SimulationError, Simulator, rollout, settled_start
from sim.physics import Physics, max_angular_frequency, node_masses
from sim.truss import load_truss, truss_from_dict, truss_to_dict

TABLE = load_truss("examples/table.json")
SMALL = load_truss("examples/small.json")


@pytest.fixture(autouse=True, params=BACKENDS)
def backend(request, monkeypatch):
    """Every physics test runs on both backends."""
    monkeypatch.setenv("TRUSS_SIM_BACKEND", request.param)
    return request.param


def beam_truss(z: float = 0.0, length: float = 0.17) -> object:
    """Two joints joined by one active beam along x, at height z."""
    return truss_from_dict(
        {
            "format": "truss/1",
            "nodes": [[0, 0, z], [length, 0, z]],
            "beams": [[0, 1]],
            "channels": {"count": 1},
            "actuator": {},
        }
    )


def mirror_maps(truss, tol=1e-6):
    """Node and beam mirror permutations for the y = 0 plane."""
    refl = truss.nodes * [1, -1, 1]
    dist = np.linalg.norm(truss.nodes[:, None] - refl[None], axis=2)
    node_m = dist.argmin(axis=1)
    assert dist[np.arange(len(node_m)), node_m].max() < tol
    index = {tuple(sorted(b)): k for k, b in enumerate(truss.beams.tolist())}
    beam_m = np.array([index[tuple(sorted(node_m[b]))] for b in truss.beams])
    return node_m, beam_m


def symmetric_channels(truss, node_m, beam_m):
    """Beams on the +y side -> channel 0, their mirrors -> 1, beams mapped to themselves -> the
    first self-mirrored channel."""
    a, b = truss.mirror_pairs[0]
    s = truss.self_mirrored[0]
    ch = np.full(truss.n_beams, s)
    ycent = truss.nodes[truss.beams].mean(axis=1)[:, 1]
    ch[(beam_m != np.arange(truss.n_beams)) & (ycent > 0)] = a
    ch[(beam_m != np.arange(truss.n_beams)) & (ycent < 0)] = b
    return np.where(truss.passive, -1, ch)


def test_ground_reaction_equals_weight_at_rest():
    sim = Simulator(TABLE, np.zeros((1, TABLE.n_beams), int))
    sim.run(8.0)
    weight = sim.masses.sum() * sim.physics.gravity_m_per_s2
    normal = sim.contact_forces()[0, :, 2].sum()
    assert abs(normal - weight) / weight < 2e-3
    touching = np.flatnonzero(sim.contact_forces()[0, :, 2] > 0)
    assert sorted(touching) == sorted(TABLE.group("feet"))


@pytest.mark.parametrize("ratio", [0.5, 0.95])
def test_push_below_mu_n_does_not_move(ratio):
    t = beam_truss()
    sim = Simulator(t, [[0]], Physics(drag_per_s=0.0))
    mu, g = sim.physics.friction, sim.physics.gravity_m_per_s2
    force = np.zeros((2, 3, 1))
    force[:, 0, 0] = ratio * mu * sim.masses[:, 0] * g
    sim.external_force = force
    sim.run(1.0)
    assert np.abs(sim.positions[0] - t.nodes).max() < 1e-12
    friction = sim.contact_forces()[0, :, 0]
    assert np.allclose(friction, -force[:, 0, 0], rtol=1e-9)


def test_push_above_mu_n_accelerates_at_f_minus_mu_n_over_m():
    t = beam_truss()
    sim = Simulator(t, [[0]], Physics(drag_per_s=0.0))
    mu, g = sim.physics.friction, sim.physics.gravity_m_per_s2
    m = sim.masses[:, 0]
    push = 1.5 * mu * m * g
    force = np.zeros((2, 3, 1))
    force[:, 0, 0] = push
    sim.external_force = force
    seconds = 1.0
    sim.run(seconds)
    expected_a = (push.sum() - mu * m.sum() * g) / m.sum()
    x = sim.positions[0][:, 0].mean() - t.nodes[:, 0].mean()
    measured_a = 2 * x / seconds**2
    assert abs(measured_a - expected_a) / expected_a < 2e-3  # symplectic Euler: O(dt/T) bias
    v = sim.velocities[0][:, 0].mean()
    assert abs(v - expected_a * seconds) / (expected_a * seconds) < 1e-9


def test_beam_reaches_commanded_length_at_actuator_speed():
    t = beam_truss(z=1.0)
    sim = Simulator(t, [[0]], Physics(gravity_m_per_s2=0.0))
    speed, l0, l1 = t.actuator.speed_m_per_s, t.build_lengths[0], t.actuator.extended_length_m
    sim.set_valves([[True]])
    travel = (l1 - l0) / speed
    prev = sim.lengths()[0, 0]
    for _ in range(int(travel / 0.25)):
        sim.run(0.25)
        now = sim.lengths()[0, 0]
        assert now - prev <= speed * 0.25 + 1e-4  # never jumps ahead of the actuator
        assert abs(sim.rest_lengths[0, 0] - (l0 + speed * sim.time)) < 1e-9
        prev = now
    assert abs(sim.lengths()[0, 0] - (l0 + speed * sim.time)) < 2e-4
    sim.run(travel - sim.time + 1.0)
    assert abs(sim.lengths()[0, 0] - l1) < 1e-5
    sim.set_valves([[False]])
    sim.run(travel + 1.0)
    assert abs(sim.lengths()[0, 0] - l0) < 1e-5


@pytest.mark.parametrize(
    ("truss", "rows"),
    [(SMALL, (("a", "b", "s"), ("s",), ())), (TABLE, (("a", "b"), ("s",), ()))],
    ids=["small", "table"],
)
def test_mirror_symmetric_design_moves_symmetrically(truss, rows):
    """Mirror-exact geometry, a symmetric channel map and pattern: joints stay mirror images to
    1e-8 m while the truss moves by centimetres. (Gaits that make a truss rock onto a diagonal
    pair of feet are a real bifurcation: there, rounding picks a side, as it would on a floor.)"""
    refl = np.array([1.0, -1.0, 1.0])
    node_m, _ = mirror_maps(truss, tol=truss.symmetry.tolerance_m)
    d = truss_to_dict(truss)
    d["nodes"] = (0.5 * (truss.nodes + truss.nodes[node_m] * refl)).tolist()
    t = truss_from_dict(d)
    node_m, beam_m = mirror_maps(t, tol=1e-12)
    ch = symmetric_channels(t, node_m, beam_m)
    a, b = t.mirror_pairs[0]
    names = {"a": a, "b": b, "s": t.self_mirrored[0]}
    pattern = np.zeros((len(rows), t.n_channels), bool)
    for i, row in enumerate(rows):
        pattern[i, [names[c] for c in row]] = True
    sim = Simulator(t, ch[None])
    traj = rollout(sim, pattern[None], 12.0, record_every_s=1.0)
    pos = traj.positions[:, 0]
    err = np.abs(pos - pos[:, node_m] * refl).max()
    moved = np.abs(pos[-1] - pos[0]).max()
    assert moved > 0.02
    assert err < 1e-8


def test_batched_equals_one_at_a_time_exactly():
    rng = np.random.default_rng(7)
    B = 5
    ch = rng.integers(0, TABLE.n_channels, (B, TABLE.n_beams))
    pat = rng.random((B, 4, TABLE.n_channels)) < 0.5
    start = settled_start(TABLE)
    batched = Simulator(TABLE, ch)
    batched.reset(start)
    together = rollout(batched, pat, 6.0, record_every_s=1.0).positions
    for b in range(B):
        alone = Simulator(TABLE, ch[b : b + 1])
        alone.reset(start)
        single = rollout(alone, pat[b : b + 1], 6.0, record_every_s=1.0).positions
        assert np.array_equal(single[:, 0], together[:, b])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_a_restarted_design_moves_exactly_as_a_new_simulator_of_its_own(dtype):
    """`Simulator.restart` mid-run: the restarted designs follow a fresh simulator with their
    variation bit for bit, and the designs left alone are not disturbed."""
    from sim.engine import Variation

    rng = np.random.default_rng(11)
    B = 4
    ch = np.where(SMALL.passive, -1, rng.integers(0, SMALL.n_channels, (B, SMALL.n_beams)))
    valves = rng.random((3, B, SMALL.n_channels)) < 0.5
    start = settled_start(SMALL)
    shared = Simulator(SMALL, ch, dtype=dtype)
    shared.reset(start)
    undisturbed = Simulator(SMALL, ch, dtype=dtype)
    undisturbed.reset(start)
    for sim in (shared, undisturbed):
        sim.set_valves(valves[0])
        sim.advance(700)
    which = np.array([2, 0])
    var = Variation(
        friction=[1.2, 0.8], stiffness=[0.9, 1.1], speed=[1.15, 0.85], mass=[1.05, 0.95]
    )
    moved = start[None] + np.array([[[0.3, -0.1, 0.0]], [[-0.2, 0.4, 0.0]]])
    shared.restart(which, moved, var)
    fresh = Simulator(SMALL, ch[which], variation=var, dtype=dtype, time_step=shared.dt)
    fresh.reset(moved)
    for v in valves[1:]:
        shared.set_valves(v)
        fresh.set_valves(v[which])
        undisturbed.set_valves(v)
        for sim in (shared, fresh, undisturbed):
            sim.advance(900)
    np.testing.assert_array_equal(shared.positions[which], fresh.positions)
    np.testing.assert_array_equal(shared.velocities[which], fresh.velocities)
    np.testing.assert_array_equal(shared.z_min[:, which], fresh.z_min)
    others = [1, 3]
    np.testing.assert_array_equal(shared.positions[others], undisturbed.positions[others])
    with pytest.raises(SimulationError, match="stability bound"):
        shared.restart([1], start[None], Variation(stiffness=50.0, mass=0.02))
    with pytest.raises(SimulationError, match="positions"):
        shared.restart([1], start)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_designs_a_rollout_settles_stop_and_the_others_step_on_unchanged(dtype):
    """`rollout(settled=...)`: the designs named at a row end keep their state from there on
    (frames, valves, z_min); the others move bit for bit as in the full rollout, in the
    `Simulator.take` copy that steps them (with variations, on both backends)."""
    from sim.engine import Variation

    rng = np.random.default_rng(5)
    B = 20  # a block of designs, then after the first stop fewer than the kernel's block
    ch = np.where(SMALL.passive, -1, rng.integers(0, SMALL.n_channels, (B, SMALL.n_beams)))
    pat = rng.random((B, 3, SMALL.n_channels)) < 0.5
    var = Variation(friction=rng.uniform(0.7, 1.3, B), speed=rng.uniform(0.8, 1.2, B))
    start = settled_start(SMALL)
    asked = []

    def settled(cur, rows):
        asked.append(rows.copy())
        return np.isin(rows, [3, 4, 17]) if len(asked) == 1 else rows % 2 == 0

    traj = {}
    for how in (None, settled):
        sim = Simulator(SMALL, ch, variation=var, dtype=dtype)
        sim.reset(start)
        traj[how] = rollout(sim, pat, 3.0, step_seconds=1.0, record_every_s=0.5, settled=how)
    full, cut = traj[None], traj[settled]
    assert len(asked) == 2 and len(asked[1]) == B - 3  # asked at 1 s and 2 s, not at the end
    first, second = [3, 4, 17], [b for b in asked[1] if b % 2 == 0]
    going = [b for b in range(B) if b not in first + second]
    np.testing.assert_array_equal(cut.times, full.times)
    np.testing.assert_array_equal(cut.positions[:, going], full.positions[:, going])
    np.testing.assert_array_equal(cut.valves[:, going], full.valves[:, going])
    np.testing.assert_array_equal(cut.z_min[going], full.z_min[going])
    for stopped, frame in ((first, 2), (second, 4)):  # frames every 0.5 s: 1 s is frame 2
        np.testing.assert_array_equal(
            cut.positions[: frame + 1, stopped], full.positions[: frame + 1, stopped]
        )
        assert (cut.positions[frame:, stopped] == cut.positions[frame, stopped]).all()
    assert not np.array_equal(full.positions[-1, first], full.positions[2, first])
    with pytest.raises(SimulationError, match="take"):
        Simulator(SMALL, ch).take([B])


def random_table_gait(seed: int = 3):
    """A random channel map and a random 4-step pattern on the table (it walks ~0.3 m in 24 s)."""
    rng = np.random.default_rng(seed)
    ch = np.where(TABLE.passive, -1, rng.integers(0, TABLE.n_channels, TABLE.n_beams))
    return ch, rng.random((4, TABLE.n_channels)) < 0.5


def walk(dt=None, dtype=np.float64, seconds=24.0):
    ch, pattern = random_table_gait()
    sim = Simulator(TABLE, ch[None], time_step=dt, dtype=dtype)
    sim.reset(settled_start(TABLE))
    return rollout(sim, pattern[None], seconds).final[0]


def test_halving_the_time_step_changes_a_walk_only_a_little():
    """A 24 s gait on the table: the centroid moves D; halving dt (1 ms -> 0.5 ms) moves the final
    centroid by less than 1 % of D and no joint by more than 3 mm (measured: 0.05 mm, 0.5 mm)."""
    coarse, fine = walk(1e-3), walk(5e-4)
    moved = np.linalg.norm((fine.mean(axis=0) - settled_start(TABLE).mean(axis=0))[:2])
    assert moved > 0.1
    shift = np.linalg.norm((coarse.mean(axis=0) - fine.mean(axis=0))[:2])
    assert shift < 0.01 * moved
    assert np.abs(coarse - fine).max() < 3e-3


def test_energy_does_not_grow_without_actuation():
    lifted = TABLE.nodes + [0.0, 0.0, 0.02]
    sim = Simulator(TABLE, np.zeros((1, TABLE.n_beams), int))
    sim.reset(lifted)
    # Give it a spin too, so kinetic energy is not only from falling.
    sim.v[:, 0, 0] = -2.0 * (sim.x[:, 1, 0])
    sim.v[:, 1, 0] = 2.0 * (sim.x[:, 0, 0])
    e0 = sim.energy()[0]
    energies = []
    for _ in range(300):
        sim.advance(10)
        energies.append(sim.energy()[0])
    energies = np.array(energies)
    assert energies.max() <= e0 + 1e-6
    assert energies[-1] < e0 - 0.1  # falling and sliding dissipated something


def test_time_step_is_inside_the_computed_stability_bound():
    sim = Simulator(TABLE, np.zeros((1, TABLE.n_beams), int))
    assert sim.dt <= 0.6 * sim.stability_bound
    # The bound is a true upper bound on the highest natural frequency of the actual network.
    p = sim.physics
    m = node_masses(TABLE.n_nodes, TABLE.beams, p)
    V = TABLE.n_nodes
    K = np.zeros((3 * V, 3 * V))
    for (i, j), n in zip(
        TABLE.beams, TABLE.nodes[TABLE.beams[:, 1]] - TABLE.nodes[TABLE.beams[:, 0]], strict=True
    ):
        u = n / np.linalg.norm(n)
        k = p.stiffness_n_per_m * np.outer(u, u)
        for a, bb, sgn in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            K[3 * a : 3 * a + 3, 3 * bb : 3 * bb + 3] += sgn * k
    minv = 1 / np.sqrt(np.repeat(m, 3))
    w_true = np.sqrt(np.linalg.eigvalsh(minv[:, None] * K * minv[None, :]).max())
    w_bound = max_angular_frequency(V, TABLE.beams, m, p.stiffness_n_per_m)
    assert w_true <= w_bound
    assert w_true > 0.3 * w_bound  # and not absurdly loose
    with pytest.raises(SimulationError, match="stability bound"):
        Simulator(TABLE, np.zeros((1, TABLE.n_beams), int), time_step=1.01 * sim.stability_bound)


def test_float32_tracks_float64():
    """The same 24 s walk in float32 ends within 1 cm of float64 (measured: 2.6 mm)."""
    assert np.abs(walk(dtype=np.float32) - walk()).max() < 1e-2
