"""Goal-conditioned policies without torch: the `goal` field of `truss-obs/2`, the shared goal
rules (`sim.goals`), the goal flag of policy files, and a run's waypoint account
(`host.goals_run`). The host end to end is in test_host_e2e.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from host_helpers import GOAL_AHEAD_MASK, GOAL_ELSE_MASK, write_goal_policy

from export.policy import PolicyFormatError, load_policy
from host.goals_run import GoalRun
from sim.errors import SettingError
from sim.goals import (
    HALF_TURN_S,
    REACHED_M,
    goal_status,
    load_goal_file,
    parse_goal,
    time_limit_s,
)
from sim.jsonio import FileFormatError
from sim.observation import (
    ObservationError,
    build_observation,
    check_layout,
    observation_layout,
    observation_size,
    start_frame_to_world,
    travel,
)
from sim.truss import load_truss

ROOT = Path(__file__).resolve().parents[1]
SMALL = load_truss(ROOT / "examples" / "small.json")
# the policies exported before the goal field (goto.onnx takes a goal: tests/test_goto.py)
TABLE_POLICIES = sorted(
    p for p in (ROOT / "examples" / "table_policies").glob("*.onnx") if p.stem != "goto"
)
OBS1_POLICY = ROOT / "tests" / "data" / "table_forward_obs1.onnx"


def _turn(xy: np.ndarray, deg: float, about: np.ndarray) -> np.ndarray:
    t = np.radians(deg)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return (xy - about) @ rot.T + about


def _centre(pos: np.ndarray) -> np.ndarray:
    i, j = SMALL.beams[SMALL.center_beam]
    return 0.5 * (pos[i, :2] + pos[j, :2])


def _start_and_moved() -> tuple[np.ndarray, np.ndarray]:
    """The build geometry as the start pose (its front is the file's `front`), and that pose
    moved 0.3 m forward and turned 90 degrees left about its body centre."""
    start = SMALL.nodes.astype(np.float64).copy()
    front = np.asarray(SMALL.front[:2], dtype=np.float64)
    moved = start.copy()
    moved[:, :2] = _turn(start[:, :2], 90.0, _centre(start)) + 0.3 * front
    return start, moved


def _observe(pos, start, goals) -> np.ndarray:
    B = len(goals)
    return build_observation(
        SMALL,
        np.repeat(pos[None], B, 0),
        np.zeros((B, *pos.shape)),
        np.zeros((B, SMALL.n_channels), bool),
        np.full(B, 0.5),
        np.repeat(start[None], B, 0),
        goal=np.asarray(goals, dtype=np.float64),
    )


def test_goal_field_is_the_start_frame_goal_seen_from_the_current_body() -> None:
    start, moved = _start_and_moved()
    goals = [[1.0, 0.0], [0.3, 0.5], [0.3, 0.0], [-0.7, 0.0]]
    obs = _observe(moved, start, goals)
    # The body centre is 0.3 m along the start's front, facing the start's left: (1, 0) lies
    # 0.7 m further along the start's front, i.e. 0.7 m to the body's right, (0.3, 0.5) 0.5 m
    # straight ahead, (0.3, 0) on the centre, (-0.7, 0) 1 m to the body's left.
    want = [[0.0, -0.7], [0.5, 0.0], [0.0, 0.0], [0.0, 1.0]]
    np.testing.assert_allclose(obs[:, -2:], want, atol=1e-6)
    layout = observation_layout(SMALL, goal=True)
    field = layout["fields"][-1]
    assert field["name"] == "goal" and field["offset"] == obs.shape[1] - 2 == layout["size"] - 2
    assert obs.shape[1] == observation_size(SMALL, goal=True) == observation_size(SMALL) + 2
    # Without a goal the vector is the goal vector's other fields, bit for bit.
    plain = build_observation(
        SMALL,
        moved[None],
        np.zeros((1, *moved.shape)),
        np.zeros((1, SMALL.n_channels), bool),
        np.array([0.5]),
        start[None],
    )
    np.testing.assert_array_equal(plain[0], obs[0, :-2])


def test_goal_field_does_not_depend_on_where_the_world_puts_the_start() -> None:
    start, moved = _start_and_moved()
    goals = [[1.0, 0.0], [0.3, 0.5], [-0.4, 1.2]]
    ref = _observe(moved, start, goals)
    shift, about = np.array([2.0, -1.0]), _centre(start)
    start_w, moved_w = start.copy(), moved.copy()
    start_w[:, :2] = _turn(start[:, :2], 37.0, about) + shift
    moved_w[:, :2] = _turn(moved[:, :2], 37.0, about) + shift
    np.testing.assert_allclose(_observe(moved_w, start_w, goals), ref, atol=2e-6)
    # travel is the centre in the start frame; start_frame_to_world takes it back to the world.
    here = travel(SMALL, moved_w[None], start_w[None])
    np.testing.assert_allclose(here, [[0.3, 0.0]], atol=1e-12)
    world = start_frame_to_world(SMALL, here[:, None], start_w[None])[0, 0]
    np.testing.assert_allclose(world, _centre(moved_w), atol=1e-12)


def test_goal_of_the_wrong_shape_is_refused() -> None:
    start, moved = _start_and_moved()
    with pytest.raises(ObservationError, match=r"goal: expected \(2, 2\)"):
        _observe(moved, start, [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def test_layouts_of_both_formats_are_read_and_a_goal_needs_format_2() -> None:
    plain, goal = observation_layout(SMALL), observation_layout(SMALL, goal=True)
    assert plain["format"] == goal["format"] == "truss-obs/2"
    assert check_layout(plain, SMALL) is False and check_layout(goal, SMALL) is True
    assert check_layout({**plain, "format": "truss-obs/1"}, SMALL) is False
    with pytest.raises(ObservationError, match="truss-obs/1 has no goal field"):
        check_layout({**goal, "format": "truss-obs/1"}, SMALL)
    with pytest.raises(ObservationError, match="format 'truss-obs/9'"):
        check_layout({**goal, "format": "truss-obs/9"}, SMALL)
    with pytest.raises(ObservationError, match="size"):
        check_layout({**goal, "size": plain["size"]}, SMALL)


def test_policies_that_take_no_goal_load_and_run_in_either_layout_version() -> None:
    """A `truss-obs/1` file (a table forward policy written before the goal field, kept in
    tests/data) and the committed `truss-obs/2` policies without a goal."""
    assert len(TABLE_POLICIES) == 4
    formats = {}
    for path in [OBS1_POLICY, *TABLE_POLICIES]:
        p = load_policy(path)
        formats[path.name] = p.observation_layout["format"]
        assert p.goal is False and p.observation_size == observation_size(p.truss) == 305
        assert p.metadata.get("goal", "false") == "false"
        args = (
            p.truss.nodes[None],
            np.zeros((1, p.truss.n_nodes, 3)),
            np.zeros((1, p.n_channels)),
            [0.0],
        )
        assert p(p.observe(*args)).shape == (1, p.n_channels)
        with pytest.raises(ObservationError, match="takes no goal"):
            p.observe(*args, goal=np.zeros((1, 2)))
    assert formats.pop(OBS1_POLICY.name) == "truss-obs/1"
    assert set(formats.values()) == {"truss-obs/2"}


def test_parse_goal() -> None:
    np.testing.assert_array_equal(parse_goal("1.5,-0.25"), [1.5, -0.25])
    np.testing.assert_array_equal(parse_goal(" 0 , 2 "), [0.0, 2.0])
    for bad in ("1", "1,2,3", "a,b", "nan,0", "1,inf", "", "1;2"):
        with pytest.raises(SettingError, match=r"--goal .*give the goal as X,Y"):
            parse_goal(bad)
    with pytest.raises(SettingError, match="^waypoint 'x'"):
        parse_goal("x", "waypoint")


def _goals_file(tmp_path: Path, doc) -> Path:
    path = tmp_path / "tour.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


def test_load_goal_file_and_its_errors(tmp_path: Path) -> None:
    good = _goals_file(tmp_path, {"format": "truss-goals/1", "waypoints": [[0, 0], [1.0, -0.5]]})
    np.testing.assert_array_equal(load_goal_file(good), [[0.0, 0.0], [1.0, -0.5]])
    cases = [
        ('{"format": "truss-goals/1", "waypoints": [[0, 0]', "not valid JSON"),
        ({"waypoints": [[0, 0]]}, "missing 'format'"),
        ({"format": "truss-goals/2", "waypoints": [[0, 0]]}, "unsupported version"),
        ({"format": "truss-goals/1"}, "'waypoints' must be a non-empty list"),
        ({"format": "truss-goals/1", "waypoints": []}, "'waypoints' must be a non-empty list"),
        ({"format": "truss-goals/1", "waypoints": [[0, 0], [1]]}, r"waypoints\[1\] is \[1\]"),
        ({"format": "truss-goals/1", "waypoints": [[0, "a"]]}, r"waypoints\[0\] is \[0, 'a'\]"),
        ({"format": "truss-goals/1", "waypoints": [[0, 0], [0, 0], [True, 0]]}, r"waypoints\[2\]"),
    ]
    for doc, message in cases:
        path = _goals_file(tmp_path, doc)
        with pytest.raises(FileFormatError, match=message) as e:
            load_goal_file(path)
        assert str(path) in str(e.value)
    with pytest.raises(FileFormatError, match="file not found"):
        load_goal_file(tmp_path / "absent.json")


def test_time_limit_grows_with_the_distance() -> None:
    assert time_limit_s(0.0) == HALF_TURN_S == 120.0
    assert time_limit_s(1.0) == 240.0  # 0.5 m/min: 120 s per metre
    limits = [time_limit_s(d) for d in np.linspace(0.0, 5.0, 51)]
    assert all(b > a for a, b in zip(limits, limits[1:], strict=False))
    with pytest.raises(SettingError, match="goal distance"):
        time_limit_s(-0.1)


def test_goal_status() -> None:
    d, reached = goal_status(np.array([[0.0, 0.0], [0.3, 0.4], [1.0, 1.0]]), np.array([0.3, 0.3]))
    np.testing.assert_allclose(d, [np.hypot(0.3, 0.3), 0.1, np.hypot(0.7, 0.7)])
    assert reached.tolist() == [False, True, False]
    assert bool(goal_status(np.array([REACHED_M, 0.0]), np.zeros(2))[1])
    assert not bool(goal_status(np.array([REACHED_M + 1e-9, 0.0]), np.zeros(2))[1])


def test_goal_run_advances_waypoint_by_waypoint_and_times_out() -> None:
    run = GoalRun(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    assert run.current is None
    run.update(0.0, np.zeros(2))  # the first waypoint is the start: reached at once
    np.testing.assert_array_equal(run.current, [1.0, 0.0])
    run.update(10.0, np.array([0.5, 0.0]))
    np.testing.assert_array_equal(run.current, [1.0, 0.0])
    run.update(20.0, np.array([0.9, 0.05]))  # 0.11 m off: reached
    np.testing.assert_array_equal(run.current, [1.0, 1.0])
    third = run.legs[2]
    assert third.started_s == 20.0
    assert third.distance_m == pytest.approx(np.hypot(0.1, 0.95))
    assert third.limit_s == pytest.approx(time_limit_s(third.distance_m))
    run.update(20.0 + third.limit_s - 1.0, np.array([1.0, 0.5]))
    assert not run.done
    run.update(20.0 + third.limit_s + 0.5, np.array([1.0, 0.6]))
    assert run.outcome == "timed out" and run.current is None
    run.update(1e6, np.array([1.0, 1.0]))  # a run that is over stays over
    assert run.outcome == "timed out"
    lines = run.report()
    assert lines[0] == "goal: waypoint 3 of 3 not reached within its time limit"
    assert lines[1].startswith("waypoint 1 (+0.000, +0.000) m: reached after 0.0 s of 120 s")
    assert lines[2].startswith("waypoint 2 (+1.000, +0.000) m: reached after 20.0 s of 240 s")
    assert "closest 0.112 m (from 1.000 m)" in lines[2]
    assert lines[3].startswith("waypoint 3 (+1.000, +1.000) m: not reached after ")
    assert "closest 0.400 m" in lines[3]


def test_goal_run_reaches_the_last_or_stops() -> None:
    run = GoalRun(np.array([[0.5, 0.0], [0.6, 0.0]]))
    run.update(0.0, np.zeros(2))
    run.update(3.0, np.array([0.55, 0.0]))  # both within reach: both reached at once
    assert run.outcome == "reached" and [leg.reached_s for leg in run.legs] == [3.0, 3.0]
    assert run.report()[0] == "goal: reached waypoint 2 of 2, the last, after 3.0 s"
    run = GoalRun(np.array([[0.5, 0.0], [2.0, 0.0]]))
    run.update(0.0, np.zeros(2))
    run.stop()
    assert run.outcome == "stopped"
    assert run.report()[0] == "goal: the steps ran out on the way to waypoint 1 of 2"
    assert run.report()[2] == "waypoint 2 (+2.000, +0.000) m: not started"


def test_goal_run_step_bound_covers_every_time_limit() -> None:
    waypoints = np.array([[1.0, 0.0], [1.0, 2.0], [-1.0, 2.0]])
    run = GoalRun(waypoints)
    legs = [1.0, 2.0, 2.0]  # straight-line distances; each leg may start REACHED_M further
    worst = sum(time_limit_s(d + REACHED_M) for d in legs)
    assert run.max_steps(0.25) >= worst / 0.25
    assert run.max_steps(1.0) >= worst and run.max_steps(1.0) <= worst + 2 * len(legs)
    with pytest.raises(SettingError, match="waypoints"):
        GoalRun(np.zeros((0, 2)))


def test_goal_policy_file_records_its_goal_and_runs(tmp_path: Path) -> None:
    p = load_policy(write_goal_policy(tmp_path / "goto.onnx"))
    assert p.goal is True and p.metadata["goal"] == "true" and p.task == "goto"
    assert p.observation_layout == observation_layout(SMALL, goal=True)
    assert p.observation_size == observation_size(SMALL, goal=True)
    start, moved = _start_and_moved()
    args = (moved[None], np.zeros((1, *moved.shape)), np.zeros((1, 3)), [0.5], start[None])
    ahead = p.observe(*args, goal=np.array([[0.3, 0.5]]))  # 0.5 m ahead of the body
    behind = p.observe(*args, goal=np.array([[0.3, -0.5]]))  # 0.5 m behind it
    np.testing.assert_array_equal(ahead, _observe(moved, start, [[0.3, 0.5]]))
    assert p.run(ahead)["action"].tolist() == [GOAL_AHEAD_MASK]
    assert p.run(behind)["action"].tolist() == [GOAL_ELSE_MASK]
    with pytest.raises(ObservationError, match="takes a goal"):
        p.observe(*args)
    plain = load_policy(write_goal_policy(tmp_path / "plain.onnx", goal=False))
    assert plain.goal is False and plain.metadata["goal"] == "false"


def test_a_model_whose_input_does_not_fit_the_layout_is_refused(tmp_path: Path) -> None:
    D = observation_size(SMALL, goal=True)
    short = write_goal_policy(tmp_path / "short.onnx", size=D - 2)  # goal metadata
    with pytest.raises(
        PolicyFormatError,
        match=rf"input 'obs' takes {D - 2} values, the observation layout \(with the goal "
        rf"field\) has {D}",
    ):
        load_policy(short)
    long = write_goal_policy(tmp_path / "long.onnx", size=D, goal=False)
    with pytest.raises(
        PolicyFormatError, match=rf"takes {D} values, .*\(without a goal field\) has {D - 2}"
    ):
        load_policy(long)


def test_goal_flag_and_layout_must_agree(tmp_path: Path) -> None:
    import onnx

    path = write_goal_policy(tmp_path / "plain.onnx", goal=False)
    for value, message in (
        ("true", "metadata goal is 'true' but the observation layout has no goal field"),
        ("yes", "metadata goal is 'yes', expected 'true' or 'false'"),
    ):
        model = onnx.load(str(path))
        props = {p.key: p.value for p in model.metadata_props}
        del model.metadata_props[:]
        onnx.helper.set_model_props(model, {**props, "goal": value})
        bad = tmp_path / f"goal_{value}.onnx"
        bad.write_bytes(model.SerializeToString())
        with pytest.raises(PolicyFormatError, match=message):
            load_policy(bad)
