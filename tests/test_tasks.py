"""Task objectives on hand-built trajectories: known motions give known physical measures."""

from __future__ import annotations

import numpy as np
import pytest

from codesign.tasks import (
    FORWARD_LEVEL_COST_M_PER_DEG,
    HEADING_COST_M_PER_DEG,
    LEVEL_COST_M_PER_DEG,
    LEVEL_SLACK_DEG,
    TASKS,
    TURN_LEVEL_COST_DEG_PER_DEG,
    WALK_LEVEL_LIMIT_DEG,
    WALK_LEVEL_STEEPER,
    Task,
    body_measures,
    fell,
    forward_task,
    get_task,
    register_task,
    top_nodes,
    turn_task,
)
from sim.engine import Simulator, Trajectory, rollout, settled_start
from sim.motion import yaw_deg
from sim.truss import load_truss

TABLE = load_truss("examples/table.json")
START = settled_start(TABLE)


def _traj(
    frames: list[np.ndarray], cycle_s: float | None = None, seconds: float = 24.0
) -> Trajectory:
    """A trajectory of one or more designs from (B, V, 3) frames evenly over `seconds`, z_min
    from the frames."""
    pos = np.stack([np.asarray(f, dtype=np.float64) for f in frames])
    return Trajectory(
        times=np.linspace(0.0, seconds, len(frames)),
        positions=pos,
        valves=np.zeros((len(frames), pos.shape[1], TABLE.n_channels), dtype=bool),
        z_min=pos[..., 2].min(axis=0),
        cycle_s=cycle_s,
    )


def _rot_z(p: np.ndarray, deg: float) -> np.ndarray:
    c = p.mean(axis=0)
    t = np.radians(deg)
    r = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    return (p - c) @ r.T + c


def _tilt_top(deg: float) -> np.ndarray:
    """The standing pose with its tabletop joints turned by `deg` about the y axis."""
    top = top_nodes(TABLE)
    p = START.copy()
    c = p[top].mean(axis=0)
    t = np.radians(deg)
    r = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    p[top] = (p[top] - c) @ r.T + c
    return p


def test_registry_has_the_four_table_tasks() -> None:
    assert {"forward", "turn_left", "lower", "tilt"} <= set(TASKS)
    with pytest.raises(ValueError, match="unknown task"):
        get_task("fly")
    with pytest.raises(ValueError, match="already registered"):
        register_task(get_task("forward"))


def test_task_floors_are_the_targets_in_objective_units() -> None:
    from codesign.tasks import standing_height

    h0 = standing_height(TABLE)
    assert h0 == pytest.approx(START[top_nodes(TABLE), 2].mean())
    floors = {t: get_task(t).floor_for(TABLE) for t in ("forward", "turn_left", "lower", "tilt")}
    assert floors["forward"] == pytest.approx(0.5 * 24.0 / 60.0)  # 0.5 m per minute
    assert floors["turn_left"] == -10.0 and floors["tilt"] == -5.0
    assert floors["lower"] == pytest.approx(0.2 * h0)
    assert Task("x", 1.0, "", lambda m: m["drop_m"], "m", 1.0).floor_for(TABLE) == -np.inf


def test_standing_still_scores_zero_forward_and_ninety_turn_error() -> None:
    tr = _traj([START[None], START[None]])
    m = get_task("forward").measure(TABLE, tr)
    assert abs(m["forward_m"][0]) < 1e-9 and abs(m["heading_deg"][0]) < 1e-9
    assert not m["fallen"][0]
    assert get_task("turn_left").objective(TABLE, tr)[0] == pytest.approx(-90.0)
    assert get_task("tilt").objective(TABLE, tr)[0] == pytest.approx(-45.0, abs=1e-6)


def test_translated_one_metre_forward_scores_one_metre() -> None:
    moved = START + np.array([1.0, 0.0, 0.0])
    tr = _traj([START[None], (START + [0.5, 0, 0])[None], moved[None]])
    m = get_task("forward").measure(TABLE, tr)
    assert m["forward_m"][0] == pytest.approx(1.0, abs=1e-9)
    assert m["lateral_m"][0] == pytest.approx(0.0, abs=1e-9)
    assert get_task("forward").objective(TABLE, tr)[0] == pytest.approx(1.0, abs=1e-9)
    assert m["forward_m_per_min"][0] == pytest.approx(2.5)


def test_forward_is_along_the_start_heading_not_the_world_x() -> None:
    turned = _rot_z(START, 90.0)  # start facing +y
    tr = _traj([turned[None], (turned + [0.0, 0.3, 0.0])[None]])
    m = body_measures(TABLE, tr)
    assert m["forward_m"][0] == pytest.approx(0.3, abs=1e-9)


def test_rotated_ninety_left_scores_zero_turn_error_and_drift_costs_forward() -> None:
    frames = [_rot_z(START, a)[None] for a in (0.0, 30.0, 60.0, 90.0)]
    tr = _traj(frames)
    m = get_task("turn_left").measure(TABLE, tr)
    assert m["heading_deg"][0] == pytest.approx(90.0, abs=1e-6)
    assert get_task("turn_left").objective(TABLE, tr)[0] == pytest.approx(0.0, abs=1e-6)
    assert get_task("forward").objective(TABLE, tr)[0] < -0.5


def test_heading_unwraps_past_180_degrees() -> None:
    frames = [_rot_z(START, a)[None] for a in np.arange(0.0, 271.0, 45.0)]
    assert body_measures(TABLE, _traj(frames))["heading_deg"][0] == pytest.approx(270.0)


def test_lowering_and_tilting_the_top() -> None:
    top = top_nodes(TABLE)
    low = START.copy()
    low[top, 2] -= 0.1
    tilted = _tilt_top(45.0)
    tr = _traj([np.stack([START, START]), np.stack([low, tilted])])
    m = get_task("lower").measure(TABLE, tr)
    assert m["drop_m"][0] == pytest.approx(0.1)
    assert m["tilt_deg"][0] == pytest.approx(0.0, abs=1e-6)
    assert m["tilt_deg"][1] == pytest.approx(45.0, abs=1e-6)
    tilt = get_task("tilt").objective(TABLE, tr)
    assert tilt[1] == pytest.approx(0.0, abs=1e-6) and tilt[0] == pytest.approx(-45.0, abs=1e-6)
    assert get_task("lower").objective(TABLE, tr)[0] == pytest.approx(0.1)
    assert get_task("lower").objective(TABLE, tr)[1] < 0.05


def test_postures_count_only_when_held_over_the_last_two_seconds() -> None:
    """A posture reached at the last frame, by a swing passing through it, earns nothing; the
    same posture held over the last 2 s (frames 2 s apart here) earns the full score."""
    top = top_nodes(TABLE)
    tilted, low = _tilt_top(45.0), START.copy()
    low[top, 2] -= 0.1
    for pose, task, held_score, swing_score in (
        (tilted, "tilt", 0.0, -45.0),
        (low, "lower", 0.1, 0.0),
    ):
        frames = [np.stack([START, START])] * 11 + [np.stack([pose, START]), np.stack([pose, pose])]
        tr = _traj(frames)  # 13 frames over 24 s: the last two are 22 and 24 s
        assert get_task(task).hold_s == 2.0
        obj = get_task(task).objective(TABLE, tr)
        assert obj[0] == pytest.approx(held_score, abs=1e-6), task
        assert obj[1] == pytest.approx(swing_score, abs=1e-6), task
    m = body_measures(TABLE, _traj(frames), hold_s=0.0)  # no hold: the last frame alone
    assert m["held_drop_m"] == pytest.approx([0.1, 0.1])


def test_a_fallen_truss_scores_worst_on_every_task() -> None:
    """Tip the table on its side and slide it 1 m forward: it must not win anything."""
    c = START.mean(axis=0)
    r = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)
    side = (START - c) @ r.T + c
    side[:, 2] -= side[:, 2].min()
    side += [1.0, 0.0, 0.0]
    honest = START.copy()
    tr = _traj([np.stack([START, START]), np.stack([side, honest])])
    m = body_measures(TABLE, tr)
    assert m["fallen"][0] and m["body_tilt_deg"][0] > 80 and not m["fallen"][1]
    for name in ("forward", "turn_left", "lower", "tilt"):
        obj = get_task(name).objective(TABLE, tr)
        assert obj[0] == -get_task(name).fall_penalty
        assert obj[0] < obj[1], name


def test_body_touching_the_ground_is_cheating_even_if_it_recovers() -> None:
    low = START.copy()
    low[0, 2] = 0.0005  # a body joint scraped the ground at some point
    tr = _traj([START[None], low[None], (START + [0.5, 0, 0])[None]])
    assert get_task("forward").objective(TABLE, tr)[0] == -get_task("forward").fall_penalty


def test_custom_task_without_touching_the_ga() -> None:
    task = Task(
        name="_test_sidestep",
        seconds=6.0,
        description="sidestep left",
        score=lambda m: m["lateral_m"],
        units="m",
        fall_penalty=1.0,
    )
    register_task(task)
    try:
        tr = _traj([START[None], (START + [0, 0.2, 0])[None]])
        assert get_task("_test_sidestep").objective(TABLE, tr)[0] == pytest.approx(0.2)
    finally:
        TASKS.pop("_test_sidestep")


def test_measures_on_a_real_batched_rollout() -> None:
    """Objectives come back (B,) and finite, and a still truss stands honestly."""
    sim = Simulator(TABLE, np.tile(np.arange(TABLE.n_beams) % 6, (3, 1)), dtype=np.float32)
    sim.reset(START)
    pat = np.zeros((3, 2, TABLE.n_channels), dtype=bool)
    pat[1] = [[1, 0, 1, 0, 1, 0], [0, 1, 0, 1, 0, 1]]
    pat[2] = True
    tr = rollout(sim, pat, 6.0)
    for name in ("forward", "turn_left", "lower", "tilt"):
        obj = get_task(name).objective(TABLE, tr)
        assert obj.shape == (3,) and np.isfinite(obj).all()
    m = body_measures(TABLE, tr)
    assert not m["fallen"][0] and abs(m["forward_m"][0]) < 1e-3


def test_yaw_of_identical_points_is_zero() -> None:
    p = np.random.default_rng(0).normal(size=(5, 2))
    assert yaw_deg(p, p) == pytest.approx(0.0)


def test_kept_heading_and_level_count_the_worst_moment_not_just_the_end() -> None:
    """Swerving 30 degrees mid-walk costs forward score; tipping mid-lowering costs drop."""
    mid = _rot_z(START + [0.5, 0, 0], 30.0)
    tr = _traj([START[None], mid[None], (START + [1.0, 0, 0])[None]])
    m = get_task("forward").measure(TABLE, tr)
    assert m["heading_deg"][0] == pytest.approx(0.0, abs=1e-9)
    assert m["max_abs_heading_deg"][0] == pytest.approx(30.0)
    assert get_task("forward").objective(TABLE, tr)[0] == pytest.approx(
        1.0 - HEADING_COST_M_PER_DEG * 25.0
    )
    top = top_nodes(TABLE)
    tipped, low = _tilt_top(20.0), START.copy()
    low[top, 2] -= 0.1
    m = get_task("lower").measure(TABLE, _traj([START[None], tipped[None], low[None]]))
    assert m["tilt_deg"][0] == pytest.approx(0.0, abs=1e-6)
    assert m["max_tilt_deg"][0] == pytest.approx(20.0)
    assert m["score"][0] == pytest.approx(0.1 - LEVEL_COST_M_PER_DEG * (20.0 - LEVEL_SLACK_DEG))


def test_walks_keep_the_tabletop_level_at_every_frame() -> None:
    """A walk (1 m forward, or the 90 degree turn) whose tabletop tips 1 degree short of the
    level limit L at one frame pays the per-degree cost beyond the slack (L - 2) and still does
    the task; at L + 2, past the limit, it pays four times as much per degree beyond L, misses
    the goal, and its score stays honest, above the fall penalty."""
    limit = WALK_LEVEL_LIMIT_DEG
    forward, turn = get_task("forward"), get_task("turn_left")
    end_f = (START + [1.0, 0, 0])[None]
    end_t = _rot_z(START, 90.0)[None]
    steep = 1 + WALK_LEVEL_STEEPER
    for deg, cost in ((limit - 1.0, 1.0), (limit + 2.0, 2.0 + 2.0 * steep)):
        tipped = _tilt_top(deg)[None]
        tr_f = _traj([START[None], tipped, end_f])
        tr_t = _traj([START[None], _rot_z(_tilt_top(deg), 45.0)[None], end_t])
        m = forward.measure(TABLE, tr_f)
        assert m["max_tilt_deg"][0] == pytest.approx(deg, abs=1e-6) and not m["fallen"][0]
        obj_f = forward.objective(TABLE, tr_f)[0]
        obj_t = turn.objective(TABLE, tr_t)[0]
        assert obj_f == pytest.approx(1.0 - FORWARD_LEVEL_COST_M_PER_DEG * cost)
        assert obj_t == pytest.approx(-TURN_LEVEL_COST_DEG_PER_DEG * cost, abs=1e-6)
        assert bool(forward.met({**m, "fallen": m["fallen"]})[0]) == (deg < limit)
        assert not fell("forward", obj_f) and not fell("turn_left", obj_t)
    # A turn 3 degrees past the limit misses its floor; a slow walk past it too.
    steep_turn = _traj([START[None], _rot_z(_tilt_top(limit + 3.0), 45.0)[None], end_t])
    assert turn.objective(TABLE, steep_turn)[0] < turn.floor_for(TABLE)
    slow = _traj([START[None], _tilt_top(limit + 3.0)[None], (START + [0.5, 0, 0])[None]])
    assert forward.objective(TABLE, slow)[0] < forward.floor_for(TABLE)
    # The limit is a parameter; beyond it a score never reaches the fall penalty.
    loose = forward_task(level_limit_deg=limit + 5.0, name="_loose")
    assert loose.objective(TABLE, tr_f)[0] == pytest.approx(1.0)
    assert turn_task(level_limit_deg=limit + 5.0).objective(TABLE, tr_t)[0] == pytest.approx(
        0.0, abs=1e-6
    )
    flat = _traj([START[None], _tilt_top(70.0)[None], START[None]])
    for name in ("forward", "turn_left"):
        t = get_task(name)
        obj = t.objective(TABLE, flat)[0]
        assert -t.fall_penalty < obj < t.floor_for(TABLE) and not fell(name, obj), name


def test_a_fallen_walker_still_scores_exactly_the_fall_penalty() -> None:
    low = _tilt_top(12.0)
    low[0, 2] = 0.0005  # and a body joint touched the ground
    tr = _traj([START[None], low[None], (START + [1.0, 0, 0])[None]])
    for name in ("forward", "turn_left"):
        obj = get_task(name).objective(TABLE, tr)[0]
        assert obj == -get_task(name).fall_penalty and fell(name, obj), name


def _walk(xs) -> list[np.ndarray]:
    """Frames (1, V, 3) of the standing table moved `xs` metres along x, one per 0.25 s."""
    return [START[None] + [x, 0, 0] for x in xs]


def test_a_steady_walk_is_paid_the_distance_it_walked() -> None:
    """1 m in 24 s at a steady pace, two 12 s cycles: the last cycle's advance (0.5 m) kept
    over both is the distance itself; without a cycle the last frame's."""
    frames = _walk(np.linspace(0.0, 1.0, 97))  # 0.25 s apart
    assert body_measures(TABLE, _traj(frames, cycle_s=12.0))["forward_m"][0] == pytest.approx(1.0)
    assert body_measures(TABLE, _traj(frames))["forward_m"][0] == pytest.approx(1.0)


def test_a_lunge_after_the_last_whole_cycle_earns_nothing() -> None:
    """A walk of 1 m in 24 s (3 s cycles) that goes on to 25.5 s and lunges 0.3 m further
    sideways and forward: travel is read where the eighth cycle ends, at 24 s."""
    frames = _walk(np.linspace(0.0, 1.0, 97))
    frames += [START[None] + [1.0 + 0.05 * i, 0.02 * i, 0] for i in range(1, 7)]  # to 25.5 s
    tr = _traj(frames, cycle_s=3.0, seconds=25.5)
    cycled = body_measures(TABLE, tr)
    assert cycled["forward_m"][0] == pytest.approx(1.0)
    assert cycled["lateral_m"][0] == pytest.approx(0.0, abs=1e-12)
    last = body_measures(TABLE, _traj(frames, seconds=25.5))
    assert last["forward_m"][0] == pytest.approx(1.3) and last["lateral_m"][0] == pytest.approx(
        0.12
    )


def test_a_gait_that_lunges_once_and_stands_is_paid_the_pace_it_keeps() -> None:
    """0.3 m in the first 3 s, then 1 cm over the remaining 21 s (two 12 s cycles): the last
    cycle advances 0.57 cm (12 s of 21 s' creep), so forward is twice that, not 0.31 m."""
    xs = np.concatenate([np.linspace(0.0, 0.3, 13), 0.3 + np.linspace(0.0, 0.01, 85)[1:]])
    frames = _walk(xs)
    assert len(frames) == 97
    walked = body_measures(TABLE, _traj(frames, cycle_s=12.0))["forward_m"][0]
    advance = xs[96] - xs[48]
    assert walked == pytest.approx(2 * advance) and walked < 0.012
    assert body_measures(TABLE, _traj(frames))["forward_m"][0] == pytest.approx(0.31)


def test_rollout_records_its_pattern_cycle() -> None:
    sim = Simulator(TABLE, np.tile(np.arange(TABLE.n_beams) % 6, (1, 1)), dtype=np.float32)
    sim.reset(START)
    pat = np.zeros((1, 4, TABLE.n_channels), dtype=bool)
    assert rollout(sim, pat, 2.0, step_seconds=0.5).cycle_s == pytest.approx(2.0)


def test_goals_are_checked_on_physical_measures_and_a_fall_misses_every_one() -> None:
    level, steep = WALK_LEVEL_LIMIT_DEG - 1.0, WALK_LEVEL_LIMIT_DEG + 0.5
    walk = {
        "forward_m_per_min": np.array([0.6, 0.6, 0.4, 0.6, 0.6]),
        "max_abs_heading_deg": np.array([3.0, 12.0, 3.0, 3.0, 3.0]),
        "max_tilt_deg": np.array([level, level, level, steep, level]),
        "fallen": np.array([False, False, False, False, True]),
    }
    assert get_task("forward").met(walk).tolist() == [True, False, False, False, False]
    turn = {
        "turn_error_deg": np.array([9.0, 11.0, 2.0]),
        "max_tilt_deg": np.array([5.0, 5.0, steep]),
        "fallen": np.zeros(3, dtype=bool),
    }
    assert get_task("turn_left").met(turn).tolist() == [True, False, False]
    low = {
        "held_drop_m": np.array([0.05, 0.03, 0.05]),
        "start_height_m": np.full(3, 0.2),
        "max_tilt_deg": np.array([4.0, 4.0, 6.0]),
        "fallen": np.zeros(3, dtype=bool),
    }
    assert get_task("lower").met(low).tolist() == [True, False, False]
    tilt = {"tilt_error_deg": np.array([4.9, 5.1]), "fallen": np.zeros(2, dtype=bool)}
    assert get_task("tilt").met(tilt).tolist() == [True, False]
    for t in ("forward", "turn_left", "lower", "tilt"):
        assert get_task(t).goal


def _turning(rates: list[float], step_s: float = 6.0) -> Trajectory:
    """The table turning in place at `rates` (deg/s), one design per rate, over 24 s in 3 s
    frames, played as pattern rows of `step_s`."""
    times = np.arange(0.0, 24.0 + 1e-9, 3.0)
    pos = np.stack([np.stack([_rot_z(START, r * t) for r in rates]) for t in times])
    return Trajectory(
        times=times,
        positions=pos,
        valves=np.zeros((len(times), len(rates), TABLE.n_channels), dtype=bool),
        z_min=pos[..., 2].min(axis=0),
        cycle_s=4 * step_s,
        step_s=step_s,
    )


def test_a_turn_may_stop_at_any_row_end_and_scores_its_best_stop() -> None:
    from codesign.rollouts import stop_frames, stop_objectives, worst_over_worlds

    turn = get_task("turn_left")
    tr = _turning([5.0])  # 90 degrees at 18 s, 120 at the end
    assert list(stop_frames(turn, tr)) == [2, 4, 6, 8]  # 6, 12, 18 and 24 s
    times, obj = stop_objectives(turn, TABLE, tr, 1)
    assert list(times) == [6.0, 12.0, 18.0, 24.0]
    assert obj[:, 0] == pytest.approx([-60.0, -30.0, 0.0, -30.0], abs=1e-6)
    assert worst_over_worlds(turn, TABLE, tr, 1)[0] == pytest.approx(0.0, abs=1e-6)
    assert turn.objective(TABLE, tr)[0] == pytest.approx(-30.0, abs=1e-6)  # a rollout: its end
    # forward does not stop: its objective is its last frame's
    fwd = get_task("forward")
    assert list(stop_frames(fwd, tr)) == [8]
    assert worst_over_worlds(fwd, TABLE, tr, 1) == pytest.approx(fwd.objective(TABLE, tr))


def test_one_stop_serves_every_world_of_a_design() -> None:
    """An open-loop sequence cannot stop when its own world has turned enough: the stop
    is chosen for the worst world, shared by all."""
    from codesign.rollouts import worst_over_worlds

    turn = get_task("turn_left")
    tr = _turning([5.0, 7.5])  # one design in two worlds: 90 degrees at 18 s and at 12 s
    # at 12 s the worlds are 30 and 0 off, at 18 s 0 and 45 off: the best common stop is 12 s
    assert worst_over_worlds(turn, TABLE, tr, 2)[0] == pytest.approx(-30.0, abs=1e-6)
    assert worst_over_worlds(turn, TABLE, tr, 1) == pytest.approx([0.0, 0.0], abs=1e-6)


def test_a_trajectory_ended_early_keeps_its_frames_up_to_there() -> None:
    tr = _turning([5.0])
    short = tr.until(4)
    assert list(short.times) == [0.0, 3.0, 6.0, 9.0, 12.0]
    assert np.array_equal(short.positions, tr.positions[:5])
    assert short.step_s == 6.0 and short.cycle_s == tr.cycle_s


def test_measures_at_several_ends_are_those_of_the_rollout_ended_there() -> None:
    sim = Simulator(TABLE, np.tile(np.arange(TABLE.n_beams) % 6, (2, 1)), dtype=np.float64)
    sim.reset(START)
    pat = np.random.default_rng(3).random((2, 4, TABLE.n_channels)) < 0.5
    tr = rollout(sim, pat, 6.0, step_seconds=0.5, record_every_s=0.25)
    task = get_task("lower")  # held measures over the last 2 s too
    ends = [4, 9, 24]
    for k, m in zip(ends, task.measure_at(TABLE, tr, ends), strict=True):
        alone = task.measure(TABLE, tr.until(k))
        assert set(m) == set(alone)
        for name in m:
            assert np.array_equal(m[name], alone[name]), name
