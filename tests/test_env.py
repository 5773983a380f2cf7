"""The truss Gymnasium envs: API conformance, action bit order, batching, randomisation, rewards."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from codesign.env import EnvConfig, TrussEnv, TrussVecEnv
from codesign.tasks import get_task
from codesign.vecenv import derive_env_seeds
from codesign.worlds import Randomization, place
from sim.engine import Simulator, rollout, settled_start
from sim.motion import yaw_deg
from sim.observation import (
    ObservationError,
    build_observation,
    check_layout,
    decode_actions,
    encode_valves,
    observation_layout,
    observation_size,
)
from sim.truss import load_truss

SMALL = load_truss("examples/small.json")
SMALL_CH = np.where(SMALL.passive, -1, np.arange(SMALL.n_beams) % SMALL.n_channels)
FORWARD = get_task("forward")
SHORT = EnvConfig(control_period_s=1.0, episode_seconds=3.0)


@pytest.mark.parametrize("randomize", [False, True])
def test_check_env(randomize: bool) -> None:
    env = TrussEnv(SMALL, SMALL_CH, FORWARD, EnvConfig(randomize=randomize))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert obs.shape == (observation_size(SMALL),) and obs.dtype == np.float32


@pytest.mark.parametrize("n_channels", [1, 3, 6, 8])
def test_every_action_round_trips_with_bit_i_channel_i(n_channels: int) -> None:
    actions = np.arange(1 << n_channels)
    bits = decode_actions(actions, n_channels)
    assert bits.shape == (len(actions), n_channels)
    np.testing.assert_array_equal(encode_valves(bits), actions)
    for i in range(n_channels):
        np.testing.assert_array_equal(bits[1 << i], np.arange(n_channels) == i)
    assert len({tuple(b) for b in bits.tolist()}) == len(actions)
    with pytest.raises(ObservationError):
        decode_actions(np.array([1 << n_channels]), n_channels)


def test_env_action_opens_exactly_the_encoded_channels() -> None:
    env = TrussEnv(SMALL, SMALL_CH, FORWARD, SHORT)
    for a in range(env.action_space.n):
        env.reset(seed=0)
        obs, *_ = env.step(a)
        expect = (a >> np.arange(SMALL.n_channels)) & 1
        np.testing.assert_array_equal(env.core.sim.valves[0], expect.astype(bool))
        layout = {f["name"]: f for f in observation_layout(SMALL)["fields"]}
        v = layout["valves"]
        np.testing.assert_array_equal(obs[v["offset"] : v["offset"] + v["size"]], expect)


def test_vectorised_equals_single_envs_exactly_across_autoreset() -> None:
    cfg = EnvConfig(control_period_s=1.0, episode_seconds=3.0, randomize=True)
    n, seed = 3, 11
    vec = TrussVecEnv(SMALL, SMALL_CH, FORWARD, n, cfg)
    singles = [TrussEnv(SMALL, SMALL_CH, FORWARD, cfg) for _ in range(n)]
    vobs, _ = vec.reset(seed=seed)
    sobs = [e.reset(seed=s)[0] for e, s in zip(singles, derive_env_seeds(seed, n), strict=True)]
    np.testing.assert_array_equal(vobs, np.stack(sobs))
    rng = np.random.default_rng(5)
    for _ in range(7):  # two full episodes and one step into the third
        actions = rng.integers(0, 1 << SMALL.n_channels, n)
        vobs, vrew, vterm, vtrunc, info = vec.step(actions)
        for i, env in enumerate(singles):
            o, r, term, trunc, _ = env.step(int(actions[i]))
            assert vrew[i] == np.float32(r) and vterm[i] == term and not vtrunc[i] and not trunc
            if term:
                np.testing.assert_array_equal(info["final_obs"][i], o)
                o, _ = env.reset()
            np.testing.assert_array_equal(vobs[i], o)


def test_actions_of_another_shape_are_refused_with_it() -> None:
    vec = TrussVecEnv(SMALL, SMALL_CH, FORWARD, 3, EnvConfig(1.0, 3.0))
    vec.reset(seed=0)
    for bad in (np.zeros(2, np.int64), np.zeros((3, 1), np.int64)):
        said = re.escape(f"expected actions of shape (3,), got {bad.shape}")
        with pytest.raises(ValueError, match=said):
            vec.step(bad)
    vec.step(np.zeros(3, np.int64))  # the right shape still steps


def test_randomisation_draws_stay_in_their_ranges_and_reach_the_simulator() -> None:
    r = Randomization(
        friction=(0.5, 0.6),
        stiffness=(1.1, 1.2),
        speed=(0.7, 0.75),
        mass=(1.05, 1.1),
        yaw_deg=(30.0, 40.0),
        offset_m=(0.2, 0.3),
    )
    vec = TrussVecEnv(SMALL, SMALL_CH, FORWARD, 40, EnvConfig(randomize=True, ranges=r), seed=2)
    vec.reset(seed=2)
    draws = vec.core.draws
    for name in ("friction", "stiffness", "speed", "mass", "yaw_deg"):
        values = np.array([getattr(d, name) for d in draws])
        lo, hi = getattr(r, name)
        assert (values >= lo).all() and (values <= hi).all(), name
        assert values.std() > 0, f"{name} is not random"
    offsets = np.array([d.offset_m for d in draws])
    assert (offsets >= 0.2).all() and (offsets <= 0.3).all()
    sim = vec.core.sim
    np.testing.assert_allclose(sim._mu, [d.friction * sim.physics.friction for d in draws])
    start = settled_start(SMALL)
    pose = vec.core.frames[0]
    body = np.arange(SMALL.n_nodes)
    np.testing.assert_allclose(
        yaw_deg(start[None, body, :2], pose[:, body, :2]), [d.yaw_deg for d in draws], atol=1e-9
    )
    shift = pose[:, :, :2].mean(axis=1) - start[:, :2].mean(axis=0)
    np.testing.assert_allclose(shift, offsets, atol=1e-12)
    nominal = TrussVecEnv(SMALL, SMALL_CH, FORWARD, 4, EnvConfig(randomize=False))
    nominal.reset(seed=2)
    np.testing.assert_array_equal(nominal.core.frames[0], np.broadcast_to(start, (4, *start.shape)))


def test_bad_ranges_are_refused() -> None:
    with pytest.raises(ValueError, match="friction"):
        TrussEnv(SMALL, SMALL_CH, FORWARD, EnvConfig(ranges=Randomization(friction=(1.2, 1.0))))
    with pytest.raises(ValueError, match="reward"):
        TrussEnv(SMALL, SMALL_CH, FORWARD, EnvConfig(reward="dense"))


def test_shaped_return_equals_terminal_reward_and_the_rollout_objective() -> None:
    pattern = np.array([[1, 0, 1], [0, 1, 0], [1, 1, 0]], dtype=bool)
    actions = encode_valves(pattern)
    cfg = dict(control_period_s=1.0, episode_seconds=6.0)
    returns = {}
    for reward in ("terminal", "shaped"):
        env = TrussEnv(SMALL, SMALL_CH, FORWARD, EnvConfig(reward=reward, **cfg))
        env.reset(seed=0)
        rewards = [env.step(int(actions[t % 3]))[1] for t in range(6)]
        if reward == "terminal":
            assert rewards[:-1] == [0.0] * 5
        returns[reward] = sum(rewards) * env.return_scale
    sim = Simulator(SMALL, SMALL_CH[None])
    sim.reset(settled_start(SMALL))
    traj = rollout(sim, pattern[None], 6.0, step_seconds=1.0)
    traj.cycle_s = None  # the env plays actions, no looped pattern: travel at the last frame
    expect = float(FORWARD.objective(SMALL, traj)[0])
    assert returns["terminal"] == pytest.approx(expect, rel=1e-6, abs=1e-7)
    assert returns["shaped"] == pytest.approx(expect, rel=1e-5, abs=1e-6)


def test_observation_is_invariant_to_yaw_and_offset_of_the_world() -> None:
    env = TrussEnv(SMALL, SMALL_CH, FORWARD, SHORT)
    env.reset(seed=0)
    env.step(5)
    pos, vel = env.core.frames[-1], env.core.sim.velocities
    start = env.core.frames[0]
    valves, prog = env.core.sim.valves, np.array([0.5])
    ref = build_observation(SMALL, pos, vel, valves, prog, start)
    turned = place(pos[0], 73.0, (0.4, -1.2))[None]
    c = pos[0, :, :2].mean(axis=0)
    t = np.radians(73.0)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    tvel = vel.copy()
    tvel[..., :2] = vel[..., :2] @ rot.T
    tstart = start.copy()
    tstart[0, :, :2] = (start[0, :, :2] - c) @ rot.T + c + np.array([0.4, -1.2])
    out = build_observation(SMALL, turned, tvel, valves, prog, tstart)
    np.testing.assert_allclose(out, ref, atol=2e-6)


def test_layout_describes_the_vector_and_refuses_another_truss() -> None:
    layout = observation_layout(SMALL)
    assert layout["size"] == observation_size(SMALL)
    assert sum(f["size"] for f in layout["fields"]) == layout["size"]
    check_layout(layout, SMALL)
    table = load_truss("examples/table.json")
    with pytest.raises(ObservationError, match="size"):
        check_layout(layout, table)
    with pytest.raises(ObservationError, match="format"):
        check_layout({**layout, "format": "truss-obs/9"}, SMALL)


def test_vec_env_state_round_trip_continues_exactly() -> None:
    vec = TrussVecEnv(SMALL, SMALL_CH, FORWARD, 2, EnvConfig(1.0, 3.0, randomize=True))
    vec.reset(seed=4)
    vec.step(np.array([1, 2]))
    state = vec.get_state()
    a = [vec.step(np.array([k % 8, (3 * k) % 8]))[:2] for k in range(4)]
    vec.set_state(state)
    b = [vec.step(np.array([k % 8, (3 * k) % 8]))[:2] for k in range(4)]
    for (obs_a, rew_a), (obs_b, rew_b) in zip(a, b, strict=True):
        np.testing.assert_array_equal(obs_a, obs_b)
        np.testing.assert_array_equal(rew_a, rew_b)


def test_measures_read_the_same_frames_as_the_ga_at_any_control_period() -> None:
    from codesign.env import MEASURE_EVERY_S
    from codesign.rollouts import RECORD_EVERY_S

    assert MEASURE_EVERY_S == RECORD_EVERY_S
    lower = get_task("lower")
    pattern = np.array([[1, 0, 1], [0, 1, 1]], dtype=bool)
    sim = Simulator(SMALL, SMALL_CH[None])
    sim.reset(settled_start(SMALL))
    traj = rollout(sim, pattern[None], 12.0, step_seconds=3.0, record_every_s=RECORD_EVERY_S)
    expect = float(lower.objective(SMALL, traj)[0])
    for period in (3.0, 1.5, 1.0):
        env = TrussEnv(
            SMALL, SMALL_CH, lower, EnvConfig(control_period_s=period, reward="terminal")
        )
        env.reset(seed=0)
        per_row = round(3.0 / period)
        actions = encode_valves(pattern)[(np.arange(env.core.n_steps) // per_row) % 2]
        ret = sum(env.step(int(a))[1] for a in actions) * env.return_scale
        assert ret == pytest.approx(expect, rel=1e-6, abs=1e-7), period
        np.testing.assert_allclose(env.core.trajectory().times, traj.times)


def test_the_tilts_kept_frame_by_frame_measure_what_the_positions_do() -> None:
    """The env keeps the tabletop's tilt per frame (measuring after every step would else
    measure every earlier frame again): its measures equal those from the positions alone."""
    import dataclasses

    table = load_truss("examples/table.json")
    channels = np.arange(table.n_beams) % table.n_channels
    lower = get_task("lower")
    vec = TrussVecEnv(table, channels, lower, 3, EnvConfig(0.5, 3.0, randomize=True))
    vec.reset(seed=2)
    for k in range(4):
        vec.step(np.array([k % 64, (5 * k) % 64, 63]))
    traj = vec.core.trajectory()
    assert traj.top_tilt_deg.shape == traj.positions.shape[:2]
    plain = dataclasses.replace(traj, top_tilt_deg=None)
    kept, measured = lower.measure(table, traj), lower.measure(table, plain)
    for key in ("tilt_deg", "max_tilt_deg", "held_tilt_min_deg", "held_tilt_max_deg", "score"):
        np.testing.assert_array_equal(kept[key], measured[key], err_msg=key)
    assert measured["max_tilt_deg"].max() > 0.5  # the top did tilt
    np.testing.assert_array_equal(
        traj.until(5).top_tilt_deg, traj.top_tilt_deg[:6]
    )  # a prefix keeps its frames' tilts
