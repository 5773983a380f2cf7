"""The goal-conditioned task goto: goals, episodes and their reward, the mirrored turn, the
expert, the policy file and the train/evaluate/export commands on a short budget."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from codesign.design_folder import Design, load_design
from codesign.env import EnvConfig
from codesign.goto import (
    GoalEpisode,
    GotoBatch,
    GotoVecEnv,
    band_table,
    draw_goal,
    goal_episodes,
    held_out_goal_episodes,
    play_goto,
)
from codesign.goto_expert import (
    GAITS,
    Gaits,
    GotoExpert,
    distinct_rows,
    expert_period,
    goto_gaits,
)
from codesign.tasks import GOAL_RADIUS_M, get_task
from codesign.worlds import NOMINAL, EpisodeDraw
from export.design_files import Sequence
from sim.engine import Simulator, settled_start
from sim.errors import SettingError
from sim.goals import REACHED_M, time_limit_s
from sim.mirror import mirror_valves
from sim.motion import headings_deg
from sim.observation import decode_actions, encode_valves, observation_layout

ROOT = Path(__file__).resolve().parents[1]
DESIGN = load_design(ROOT / "examples" / "table_design")
GOTO = get_task("goto")
CFG = EnvConfig(control_period_s=3.0, episode_seconds=GOTO.seconds, dtype="float32")


def _batch(num: int) -> GotoBatch:
    d = DESIGN
    return GotoBatch(d.truss, d.channel_map.channels, GOTO, CFG, num, d.channel_map.contraction)


def test_goals_are_uniform_over_the_disc_and_fixed_by_their_seed() -> None:
    rng = np.random.default_rng(0)
    g = np.array([draw_goal(rng) for _ in range(4000)])
    r = np.hypot(g[:, 0], g[:, 1])
    assert r.max() <= GOAL_RADIUS_M
    # uniform over the area: a quarter of the goals within half the radius, each quadrant a quarter
    assert abs((r <= GOAL_RADIUS_M / 2).mean() - 0.25) < 0.03
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        assert abs(((sx * g[:, 0] > 0) & (sy * g[:, 1] > 0)).mean() - 0.25) < 0.03
    a, b = held_out_goal_episodes(5), held_out_goal_episodes(5)
    assert a == b and a != goal_episodes(5, 7919, None)
    assert all(e.world != NOMINAL for e in a)


def test_moving_towards_the_goal_earns_and_the_return_is_the_score() -> None:
    """The forward gait with the goal ahead earns, with it behind loses; the rewards add up to
    the metres gained (times the return scale)."""
    core = _batch(2)
    core.start_episodes(
        np.arange(2), [GoalEpisode(NOMINAL, (1.8, 0.0)), GoalEpisode(NOMINAL, (-1.8, 0.0))]
    )
    fwd = encode_valves(DESIGN.sequence("forward").pattern)
    total = np.zeros(2)
    for a in fwd:
        _, reward, ended = core.step(np.full(2, a))
        total += reward
        assert len(ended.slots) == 0
    assert total[0] > 0.1 and total[1] < -0.1
    gained = core.start_distance - core.distance
    np.testing.assert_allclose(total * core.return_scale, gained, rtol=1e-5)
    np.testing.assert_allclose(gained[0], -gained[1], rtol=0.05)


def test_a_goal_reached_at_the_start_ends_at_once_and_a_fall_costs_the_penalty() -> None:
    core = _batch(2)
    core.start_episodes(
        np.arange(2), [GoalEpisode(NOMINAL, (0.05, 0.0)), GoalEpisode(NOMINAL, (1.0, 0.0))]
    )
    _, reward, ended = core.step(np.zeros(2, dtype=np.int64))
    assert ended.slots.tolist() == [0] and ended.reached[0] and ended.time_s[0] == 0.0
    assert reward[0] * core.return_scale == pytest.approx(1.0)  # the reach bonus, no walk
    # a slot whose truss fell: the episode's return is the fall penalty, whatever it gained
    core.returned[1] = 0.4
    core.sim.z_min[:, 1] = -1.0
    _, reward, ended = core.step(np.zeros(2, dtype=np.int64))
    assert ended.slots.tolist() == [1] and ended.fallen[0] and not ended.reached[0]
    assert (reward[1] * core.return_scale + 0.4) == pytest.approx(-GOTO.fall_penalty)


def test_the_mirrored_left_turn_turns_right_at_the_same_rate() -> None:
    """turn_left and its channel mirror, one cycle each from the standing pose of the table."""
    d = DESIGN
    left = d.sequence("turn_left").pattern
    rows = np.stack([left, mirror_valves(d.truss, left)])
    sim = Simulator(d.truss, np.repeat(d.channel_map.channels[None], 2, 0))
    sim.reset(settled_start(d.truss))
    frames = [sim.positions]
    for r in range(rows.shape[1]):
        sim.set_valves(rows[:, r])
        sim.run(d.sequence("turn_left").step_seconds)
        frames.append(sim.positions)
    h = headings_deg(d.truss, np.stack(frames))[-1]
    assert h[0] > 5.0 and h[1] < -5.0
    assert abs(h[0] + h[1]) < 0.5


def test_the_expert_reads_its_phase_from_the_valves_and_its_turn_from_the_bearing() -> None:
    gaits = goto_gaits(DESIGN)
    ex = GotoExpert(DESIGN.truss, gaits)
    fields = {f["name"]: f for f in observation_layout(DESIGN.truss, goal=True)["fields"]}
    v, g = fields["valves"]["offset"], fields["goal"]["offset"]
    C = DESIGN.truss.n_channels

    def obs(valves, goal):
        o = np.zeros((1, observation_layout(DESIGN.truss, goal=True)["size"]), np.float32)
        o[0, v : v + C] = valves
        o[0, g : g + 2] = goal
        return o

    first = [encode_valves(r[:1])[0] for r in gaits.rows]
    vented = np.zeros(C)
    assert ex(obs(vented, (1.5, 0.0)))[0] == first[0]  # straight ahead: forward
    for goal in [(0.3, 1.0), (-0.5, -0.2), (-1.0, 1.0)]:  # from the vented state: the plan's gait
        assert ex(obs(vented, goal))[0] == first[ex.choose(np.array([goal]))[0]]
    for rows in gaits.rows:
        codes = encode_valves(rows)
        for r in range(len(rows) - 1):  # mid-gait the goal changes nothing (in a state of one gait)
            if ex.holds[:, codes[r]].sum() == 1:
                assert ex(obs(rows[r], (-1.0, 1.0)))[0] == codes[r + 1]
        if ex.holds[:, codes[-1]].sum() == 1 or (ex.next[:, codes[-1]] == 0).all():
            assert ex(obs(rows[-1], (1.0, 0.0)))[0] == 0  # vent after the gait
    used = set(np.concatenate([encode_valves(r) for r in gaits.rows]).tolist())
    stray_code = min(set(range(1, 1 << C)) - used)
    stray = (stray_code >> np.arange(C)) & 1  # bit i = channel i
    assert encode_valves(stray[None].astype(bool))[0] == stray_code
    assert ex(obs(stray, (1.0, 0.0)))[0] == 0
    assert GAITS == ("forward", "turn_left", "turn_right") and expert_period(gaits, None) == 3.0
    with pytest.raises(SettingError, match="control period"):
        expert_period(gaits, 1.0)


def _design_with(gait: str, row: int, valves: np.ndarray) -> Design:
    """The committed design with one row of one sequence replaced by `valves`."""
    seqs = dict(DESIGN.sequences)
    pattern = seqs[gait].pattern.copy()
    pattern[row] = valves
    seqs[gait] = Sequence(pattern, seqs[gait].seconds, seqs[gait].step_seconds)
    return Design(DESIGN.folder, DESIGN.truss, DESIGN.channel_map, DESIGN.channel_doc, seqs)


def test_a_gait_is_played_up_to_the_first_row_the_valves_cannot_tell_apart() -> None:
    rows = decode_actions(np.array([5, 9, 12, 9]), 6)
    assert distinct_rows(rows[:3]) == (3, "")
    assert distinct_rows(rows) == (3, "row 3 is the same valve state as row 1")
    assert distinct_rows(decode_actions(np.array([5, 0, 12]), 6)) == (
        1,
        "row 1 is the vented state",
    )
    # The committed design's forward sequence returns to its row 1 in its row 3.
    fwd = DESIGN.sequence("forward").pattern
    gaits = goto_gaits(DESIGN)
    assert gaits.cuts == (
        "goto plays rows 0-2 of forward's 4 (row 3 is the same valve state as row 1)",
    )
    assert (gaits.rows[0] == fwd[:3]).all() and gaits.cycle_seconds()[0] == 4 * 3.0
    assert len(gaits.rows[1]) == len(DESIGN.sequence("turn_left").pattern)
    with pytest.raises(SettingError, match="turn_left row 0 is the vented state"):
        goto_gaits(_design_with("turn_left", 0, np.zeros_like(fwd[0])))


def test_a_state_two_gaits_share_is_continued_in_the_gait_the_bearing_picks() -> None:
    """Gaits whose forward and turn_left share a state (code 9, row 1 of both): from it the
    expert plays forward's row 2 when the goal is ahead and turn_left's row 2 when it is to
    the left; to the right, where turn_right does not hold it, forward's row 2 (the first gait
    holding it)."""
    rows = tuple(decode_actions(np.array(c), 6) for c in ([5, 9, 12], [3, 9, 17], [6, 10, 18]))
    moves = np.array([[0.3, 0.0, 0.0], [0.0, 0.0, 40.0], [0.0, 0.0, -40.0]])
    ex = GotoExpert(DESIGN.truss, Gaits(rows, 3.0, moves))
    fields = {f["name"]: f for f in observation_layout(DESIGN.truss, goal=True)["fields"]}
    v, g = fields["valves"]["offset"], fields["goal"]["offset"]
    o = np.zeros((3, observation_layout(DESIGN.truss, goal=True)["size"]), np.float32)
    o[:, v : v + DESIGN.truss.n_channels] = rows[0][1]
    o[:, g : g + 2] = [(1.0, 0.0), (-0.3, 1.0), (-0.3, -1.0)]
    assert ex.choose(o[:, g : g + 2].astype(np.float64)).tolist() == [0, 1, 2]
    assert ex(o).tolist() == [12, 17, 12]


def test_the_expert_reaches_near_goals_in_any_direction() -> None:
    d = DESIGN
    ex = GotoExpert(d.truss, goto_gaits(d))
    world = EpisodeDraw(friction=0.8, speed=0.9, yaw_deg=40.0, offset_m=(0.2, -0.1))
    goals = [(0.6, 0.0), (0.0, 0.6), (-0.4, -0.4)]
    eps = [GoalEpisode(world, g) for g in goals]
    res = play_goto(d, GOTO, CFG, eps, ex, slots=3, label=ex)
    assert res.success.all(), res.goal_distance_m
    assert (res.goal_distance_m <= REACHED_M).all()
    assert (res.time_s <= [time_limit_s(math.hypot(*g)) for g in goals]).all()
    assert (res.transitions["action"] == res.transitions["label"]).all()
    assert len(res.transitions["obs"]) == res.steps.sum()
    # by band: all three goals lie in 0.5-1 m
    row = band_table({"expert": res})[1]
    assert row["goals"] == 3 and row["expert"]["success"] == 1.0


def test_goto_envs_end_their_episodes_on_their_own_and_resume_exactly() -> None:
    d = DESIGN
    cfg = EnvConfig(
        control_period_s=3.0, episode_seconds=GOTO.seconds, randomize=True, dtype="float32"
    )
    env = GotoVecEnv(d.truss, d.channel_map.channels, GOTO, 4, cfg, seed=3)
    obs, _ = env.reset()
    assert obs.shape == (4, observation_layout(d.truss, goal=True)["size"])
    ex = GotoExpert(d.truss, goto_gaits(d))
    ends = []
    for _ in range(6):
        obs, reward, term, trunc, info = env.step(ex(obs))
        ends.append(term.copy())
    snap = env.get_state()
    after = [env.step(ex(obs)) for _ in range(3)]
    env.set_state(snap)
    again = [env.step(ex(obs)) for _ in range(3)]
    for a, b in zip(after, again, strict=True):
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    # a goal within reach ends its env's episode alone, and that env starts a new one at once
    env.core.start_episodes(np.array([1]), [GoalEpisode(NOMINAL, (0.0, 0.0))])
    obs, reward, term, _, info = env.step(np.zeros(4, dtype=np.int64))
    assert term[1] and info["_final_obs"][1] and env.core.active.all()
    assert info["episode_length"][1] == 1 and env.core.t[1] == 0


def test_train_export_evaluate_a_goto_policy_that_the_host_runs(tmp_path, monkeypatch) -> None:
    """`train --task goto` on a short budget (the warm start's rounds, validation and PPO
    shrunk), then `export` (goal metadata), the torch-free loader and the host's observation
    path, which give the torch agent's actions, and `evaluate` by distance band."""
    import torch
    from click.testing import CliRunner

    import codesign.commands.train as train_cmd
    import codesign.goto_training as gt
    from codesign.cli import cli
    from codesign.policy_files import load_policy_file
    from export.policy import load_policy
    from host.twin import observe

    monkeypatch.setattr(gt, "WARM_EPISODES", 4)
    monkeypatch.setattr(gt, "DAGGER_ROUNDS", 1)
    monkeypatch.setattr(gt, "WARM_ITERATIONS", 300)
    monkeypatch.setattr(gt, "VALIDATION_EPISODES", 3)
    monkeypatch.setattr(train_cmd, "NUM_ENVS", 4)
    monkeypatch.setattr(train_cmd, "GOAL_ROLLOUT_STEPS", 4)
    folder = tmp_path / "design"
    shutil.copytree(ROOT / "examples" / "table_design", folder)
    runner = CliRunner()
    args = ["train", str(folder), "--task", "goto", "--updates", "1"]
    res = runner.invoke(cli, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "warm start (goto expert, DAgger)" in res.output and "of 3 goals" in res.output
    again = runner.invoke(cli, args, catch_exceptions=False)
    assert "resuming" in again.output and "at update 1/1" in again.output
    bad = runner.invoke(cli, [*args, "--control-period", "1.0", "--fresh"])
    assert isinstance(bad.exception, SettingError)
    assert "the period is the sequences' step" in str(bad.exception)
    onnx_path = tmp_path / "goto.onnx"
    res = runner.invoke(cli, ["export", str(folder), "--task", "goto", "--out", str(onnx_path)])
    assert res.exit_code == 0 and "takes a goal" in res.output, res.output
    policy = load_policy(onnx_path)
    assert policy.goal and policy.task == "goto" and policy.episode_seconds == GOTO.seconds
    assert policy.control_period == 3.0
    agent, _ = load_policy_file(folder / "policy_goto.pt", DESIGN, "goto")
    truss = policy.truss
    start = settled_start(truss)
    rng = np.random.default_rng(1)
    for k in range(5):
        pos = start + rng.normal(0, 0.01, start.shape)
        goal = rng.uniform(-2, 2, 2)
        obs = observe(truss, pos, np.zeros_like(pos), int(rng.integers(64)), k / 120, start, goal)
        want = agent.act_deterministic(torch.as_tensor(obs[None]))[0].item()
        got = encode_valves(policy(obs)[None])[0]
        assert got == want
    table = runner.invoke(cli, ["evaluate", str(folder), "--task", "goto", "--episodes", "3"])
    assert table.exit_code == 0, table.output
    for cell in ("distance (m)", "expert success", "policy mean time (s)", "all", "falls:"):
        assert cell in table.output


def test_the_committed_goto_policy_takes_a_goal_and_reaches_near_ones() -> None:
    """examples/table_policies/goto.onnx, run by the torch-free loader on the training side's
    episodes: goal metadata, the expert's control period, and two near goals reached."""
    from export.policy import load_policy

    policy = load_policy(ROOT / "examples" / "table_policies" / "goto.onnx")
    assert policy.goal and policy.metadata["goal"] == "true"
    assert policy.observation_layout == observation_layout(DESIGN.truss, goal=True)
    assert policy.control_period == 3.0 and policy.episode_seconds == GOTO.seconds
    assert policy.truss.hash == DESIGN.truss.hash
    eps = [GoalEpisode(NOMINAL, (0.5, 0.3)), GoalEpisode(NOMINAL, (-0.3, -0.5))]
    res = play_goto(DESIGN, GOTO, CFG, eps, lambda obs: policy.run(obs)["action"], slots=2)
    assert res.success.all(), res.goal_distance_m


def test_the_expert_plans_from_the_measured_cycles_of_any_design() -> None:
    """The choice comes from each gait's measured cycle, not from a cone: with the committed
    design's rows but the cycles of a design whose left turn carries the centre 0.25 m to
    the right, a goal to the right is served by the right turn, and a goal the forward cycle
    passes within reach of is walked to."""
    gaits = goto_gaits(DESIGN)
    assert gaits.moves[0, 0] > 0.0 and gaits.moves[1, 2] > 0.0  # it walks, it turns left
    other = dataclasses.replace(
        gaits,
        moves=np.array([[0.211, 0.0, 0.0], [0.076, -0.249, 42.95], [0.076, 0.249, -42.95]]),
    )
    ex = GotoExpert(DESIGN.truss, other)
    assert ex.choose(np.array([(0.0, -1.0), (0.0, 1.0), (0.2, 0.1), (1.0, 0.0)])).tolist() == [
        2,
        1,
        0,
        0,
    ]
    assert ex.plan_seconds(np.array([(0.2, 0.1)]), 0)[0] < ex.seconds[0]  # reached part-way
