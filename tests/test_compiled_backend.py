"""The compiled step equals the numpy step bit for bit, and falls back to it without numba."""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest

from codesign.rollouts import replay
from export.design_files import load_channels, load_sequences
from sim.engine import SimulationError, Simulator, Variation, settled_start
from sim.truss import load_truss, truss_from_dict

TABLE = load_truss("examples/table.json")
SMALL = load_truss("examples/small.json")
STATE = ("positions", "velocities", "rest_lengths")


def twin_sims(truss, B, dtype, seed, **kw):
    """The same random designs on both backends, started from the settled pose."""
    rng = np.random.default_rng(seed)
    ch = rng.integers(0, truss.n_channels, (B, truss.n_beams))
    sims = [Simulator(truss, ch, dtype=dtype, backend=b, **kw) for b in ("numpy", "compiled")]
    for s in sims:
        s.reset(settled_start(truss))
    return rng, sims


def assert_same(a: Simulator, b: Simulator) -> None:
    for name in STATE:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.contact_forces(), b.contact_forces())
    assert np.array_equal(a.z_min, b.z_min)
    assert np.array_equal(a.energy(), b.energy())


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["float64", "float32"])
@pytest.mark.parametrize(
    ("truss", "B"),
    [(TABLE, 6), (TABLE, 1), (SMALL, 9), (TABLE, 37), (SMALL, 150)],
    ids=["table6", "table1", "small9", "table37", "small150"],
)
def test_random_designs_and_valves_are_bit_identical(truss, B, dtype):
    """1200 steps of random channel maps under random valve changes every 100 steps, both
    backends compared after every block (the truss walks, lifts feet, lands and slides).
    Few designs are stepped one at a time, many in vectorised blocks (sim.kernel) with a
    remainder, serially or in parallel as the machine's threads allow."""
    rng, (ref, fast) = twin_sims(truss, B, dtype, seed=11)
    for _ in range(12):
        valves = rng.random((B, truss.n_channels)) < 0.5
        for s in (ref, fast):
            s.set_valves(valves)
            s.advance(100)
        assert_same(ref, fast)
    assert np.abs(ref.positions - settled_start(truss)).max() > 1e-3  # it moved


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["float64", "float32"])
def test_variations_contraction_and_external_force_are_bit_identical(dtype):
    """Per-design friction, stiffness, speed and mass, contraction settings, an external push
    and contact tracking off: still the same bits."""
    B = 4
    rng = np.random.default_rng(5)
    var = Variation(*(rng.uniform(0.7, 1.3, B) for _ in range(4)))
    con = rng.integers(1, TABLE.actuator.contraction_levels + 1, (B, TABLE.n_beams))
    rng, (ref, fast) = twin_sims(TABLE, B, dtype, seed=2, variation=var, contraction=con)
    push = rng.normal(0.0, 2.0, (TABLE.n_nodes, 3, B))
    for step in range(10):
        valves = rng.random((B, TABLE.n_channels)) < 0.5
        for s in (ref, fast):
            s.external_force = push if step % 2 else None
            s.track_contacts = step < 5
            s.set_valves(valves)
            s.advance(110)
        for name in STATE:
            assert np.array_equal(getattr(ref, name), getattr(fast, name)), (step, name)


def test_task_replays_of_the_committed_design_are_identical(monkeypatch):
    """The four tasks of examples/table_design replayed in float64 on each backend."""
    cmap = load_channels("examples/table_design/channels.json", TABLE)
    seqs = load_sequences("examples/table_design/sequences.json", TABLE, cmap)
    results = {}
    for backend in ("numpy", "compiled"):
        monkeypatch.setenv("TRUSS_SIM_BACKEND", backend)
        results[backend] = {
            task: replay(TABLE, cmap.channels, s.pattern, task, contraction=cmap.contraction)
            for task, s in seqs.items()
        }
    assert len(results["numpy"]) == 4
    for task, (traj, measures) in results["numpy"].items():
        other_traj, other = results["compiled"][task]
        assert measures == other, task
        assert np.array_equal(traj.positions, other_traj.positions), task


def test_unknown_backend_is_refused(monkeypatch):
    with pytest.raises(SimulationError, match="backend: expected one of compiled, numpy"):
        Simulator(SMALL, np.zeros((1, SMALL.n_beams), int), backend="cuda")
    monkeypatch.setenv("TRUSS_SIM_BACKEND", "gpu")
    with pytest.raises(SimulationError, match="TRUSS_SIM_BACKEND: expected one of"):
        Simulator(SMALL, np.zeros((1, SMALL.n_beams), int))


def test_without_numba_the_numpy_step_runs_and_one_line_says_so():
    code = (
        "import sys; sys.modules['numba'] = None\n"
        "import numpy as np\n"
        "from sim.engine import Simulator\n"
        "from sim.truss import load_truss\n"
        "t = load_truss('examples/small.json')\n"
        "for _ in range(2):\n"
        "    s = Simulator(t, np.zeros((1, t.n_beams), int))\n"
        "    s.advance(5)\n"
        "print(s.backend)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "numpy"
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "numba cannot be imported" in lines[0], out.stderr


def test_simulators_in_two_threads_at_once_give_the_main_thread_result():
    """Batches stepped from two Python threads concurrently (an emulator's thread beside the
    main loop) run serially there and equal a run in the main thread."""
    rng = np.random.default_rng(4)
    ch = rng.integers(0, SMALL.n_channels, (3, SMALL.n_beams))
    valves = rng.random((3, SMALL.n_channels)) < 0.5

    def run(out, i):
        s = Simulator(SMALL, ch)
        s.set_valves(valves)
        s.advance(3000)
        out[i] = s.positions

    expect: dict = {}
    run(expect, 0)
    got: dict = {}
    threads = [threading.Thread(target=run, args=(got, i)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert np.array_equal(got[0], expect[0]) and np.array_equal(got[1], expect[0])


def _hub(n: int):
    """A hub joint holding n beams, spokes to a ring of n joints on the floor."""
    ring = [
        [0.2 * np.cos(a), 0.2 * np.sin(a), 0.0] for a in np.linspace(0, 6.28, n, endpoint=False)
    ]
    return truss_from_dict(
        {
            "format": "truss/1",
            "nodes": [[0, 0, 0.05], *ring],
            "beams": [[0, i] for i in range(1, n + 1)],
            "channels": {"count": 2},
            "actuator": {},
        }
    )


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("B", [3, 40])
def test_a_joint_of_many_beams_sums_in_numpys_pairwise_order(B, dtype):
    """A hub of 27 beams (numpy's pairwise sum with a remainder) under random valves."""
    t = _hub(27)
    rng = np.random.default_rng(8)
    ch = rng.integers(0, 2, (B, t.n_beams))
    ref, fast = (Simulator(t, ch, dtype=dtype, backend=b) for b in ("numpy", "compiled"))
    for _ in range(4):
        valves = rng.random((B, 2)) < 0.5
        for s in (ref, fast):
            s.set_valves(valves)
            s.advance(150)
        for name in STATE:
            assert np.array_equal(getattr(ref, name), getattr(fast, name)), name


def test_a_joint_beyond_numpys_pairwise_block_is_refused_by_the_compiled_backend():
    """A hub holding 130 beams: the numpy step takes it, the compiled one says why not."""
    t = _hub(130)
    Simulator(t, np.zeros((1, 130), int), backend="numpy").advance(2)
    with pytest.raises(SimulationError, match="a joint holds 130 beams"):
        Simulator(t, np.zeros((1, 130), int), backend="compiled")
