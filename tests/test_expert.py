"""The rollout expert: it pauses, stops or plays on the sequence, never does worse than it, and
reports what it played."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from codesign.design_folder import open_loop_actions
from codesign.env import EnvConfig, TrussBatch
from codesign.expert import rollout_expert
from codesign.tasks import forward_task, turn_task
from export.design_files import Sequence
from sim.truss import load_truss

SMALL = load_truss("examples/small.json")
SMALL_CH = np.where(SMALL.passive, -1, np.arange(SMALL.n_beams) % SMALL.n_channels)
# The small truss tips its top far while it walks: a walk without the table's level limit,
# so that the expert's choices show in the objective (the level cost is the tasks' tests').
FORWARD = forward_task(level_limit_deg=90.0, name="_ex_forward")
CFG = EnvConfig(control_period_s=0.5, episode_seconds=6.0, randomize=True)
ROWS = np.array([[1, 0, 1], [0, 1, 0], [1, 1, 0], [0, 0, 1]], dtype=bool)
# A 4 s sequence of 1 s steps at 0.5 s control periods that stops (holds its last row) 2 s
# before the episode ends, as a turn's sequence does: the slack its pauses may spend.
BASE = open_loop_actions(Sequence(ROWS, 4.0, 1.0), 12, 0.5)
LOOPED = open_loop_actions(Sequence(ROWS, 6.0, 1.0), 12, 0.5)  # its rows for the whole episode
PLAYED = 8  # steps the sequence plays before it holds


def _worlds(n: int, seed: int) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


def _play(actions: np.ndarray, seed: int, n: int) -> np.ndarray:
    """Objectives (n,) of per-world action lists (T, n) played in the worlds of `seed`."""
    core = TrussBatch(SMALL, SMALL_CH, FORWARD, CFG, n)
    core.reset(_worlds(n, seed))
    for a in actions:
        core.step(a)
    return FORWARD.objective(SMALL, core.trajectory())


def test_the_expert_is_never_worse_than_the_sequence_and_reports_what_it_played() -> None:
    n = 3
    ex = rollout_expert(
        SMALL, SMALL_CH, FORWARD, CFG, _worlds(n, 4), LOOPED, decide_every=2, played=PLAYED
    )
    t = len(BASE)
    assert ex.obs.shape[:2] == (t, n) and ex.actions.shape == (t, n)
    # Decisions hold for a whole sequence step; each plays the sequence's next row or holds
    # the state, and a hold delays the rest of the sequence.
    np.testing.assert_array_equal(ex.actions[0::2], ex.actions[1::2])
    for w in range(n):
        clock, held = 0, 0
        for d in range(0, t, 2):
            if ex.actions[d, w] == LOOPED[clock]:
                clock += 2
            else:
                assert ex.actions[d, w] == held
            held = ex.actions[d, w]
        assert clock < t  # this world paused: its sequence ran behind the episode's clock
    # Replaying its actions in the same worlds gives what it reports; the sequence likewise.
    np.testing.assert_allclose(_play(ex.actions, 4, n), ex.objective, rtol=1e-6, atol=1e-9)
    seq = _play(np.repeat(BASE[:, None], n, axis=1), 4, n)
    np.testing.assert_allclose(seq, ex.sequence_objective, rtol=1e-6, atol=1e-9)
    assert np.all(ex.objective >= ex.sequence_objective - 1e-9)
    # Pausing in the sequence's slack gained (three random worlds of a hand-made sequence).
    assert ex.deviations >= n and ex.objective.mean() > ex.sequence_objective.mean()
    # Shaped returns-to-go: the whole return at t = 0 is the objective, nothing is left at the end.
    np.testing.assert_allclose(
        ex.returns_to_go[0] * FORWARD.fall_penalty, ex.objective, rtol=1e-5, atol=1e-7
    )


def test_a_margin_larger_than_any_gain_keeps_the_sequence() -> None:
    ex = rollout_expert(
        SMALL, SMALL_CH, FORWARD, CFG, _worlds(2, 4), LOOPED, 2, margin=1e9, played=PLAYED
    )
    assert ex.deviations == 0
    np.testing.assert_array_equal(ex.actions, np.repeat(BASE[:, None], 2, axis=1))
    np.testing.assert_allclose(ex.objective, ex.sequence_objective, rtol=1e-9)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="decide_every"):
        rollout_expert(SMALL, SMALL_CH, FORWARD, CFG, _worlds(1, 0), BASE, 0)
    with pytest.raises(ValueError, match="base has 3 actions"):
        rollout_expert(SMALL, SMALL_CH, FORWARD, CFG, _worlds(1, 0), BASE[:3], 2)


def test_a_task_whose_sequence_stops_may_stop_early_and_a_stopped_sequence_may_play_on() -> None:
    # Target 0 deg: standing still (holding the vented start for good) is the best plan, and
    # only the stop plan holds for good; a walk-like task (no stop) keeps the sequence.
    turn0 = turn_task(target_deg=0.0, name="_ex_turn0", level_limit_deg=90.0)
    ex = rollout_expert(SMALL, SMALL_CH, turn0, CFG, _worlds(2, 4), LOOPED, 2)
    assert (ex.actions == 0).all() and np.allclose(ex.objective, 0.0)
    assert (ex.sequence_objective < -1.0).all()
    no_stop = dataclasses.replace(turn0, stops=False)
    ex = rollout_expert(SMALL, SMALL_CH, no_stop, CFG, _worlds(2, 4), LOOPED, 2)
    assert ex.deviations == 0 and (ex.actions == LOOPED[:, None]).all()
    # Held after 6 steps the sequence falls in these worlds; the expert plays one more row of
    # it (looped) and then holds, which stands.
    ex = rollout_expert(SMALL, SMALL_CH, no_stop, CFG, _worlds(2, 4), LOOPED, 2, played=6)
    assert (ex.sequence_objective == -no_stop.fall_penalty).all()
    assert (ex.actions[:8] == LOOPED[:8, None]).all() and (ex.actions[8:] == LOOPED[7]).all()
    assert (ex.objective > -no_stop.fall_penalty).all()
