"""A design folder as training reads it: the sequence's actions and the env of each task."""

from __future__ import annotations

import numpy as np
import pytest

from codesign.design_folder import env_config, load_design, open_loop_actions
from codesign.tasks import get_task
from export.design_files import Sequence
from sim.errors import SettingError
from sim.observation import encode_valves

ROWS = np.array([[1, 0], [0, 1], [1, 1]], dtype=bool)


def test_the_sequence_loops_its_rows_for_its_seconds_then_holds_the_last_row_played() -> None:
    # 3 rows of 2 s, played for 10 s at 1 s periods: rows 0 0 1 1 2 2 0 0 1 1, then row 1 held
    acts = open_loop_actions(Sequence(ROWS, 10.0, 2.0), 14, 1.0)
    rows = [0, 0, 1, 1, 2, 2, 0, 0, 1, 1, 1, 1, 1, 1]
    np.testing.assert_array_equal(acts, encode_valves(ROWS[rows]))
    # at its own step, by default
    np.testing.assert_array_equal(
        open_loop_actions(Sequence(ROWS, 6.0, 2.0), 4), encode_valves(ROWS[[0, 1, 2, 2]])
    )
    with pytest.raises(SettingError, match="does not divide the sequence step 2 s"):
        open_loop_actions(Sequence(ROWS, 6.0, 2.0), 4, 0.75)


def test_a_turn_policy_plays_the_time_limit_and_the_others_their_sequence() -> None:
    design = load_design("examples/table_design")
    turn = get_task("turn_left")
    assert turn.stops and turn.time_limit_s > turn.seconds >= design.sequence("turn_left").seconds
    assert env_config(design, turn, False).episode_seconds == turn.time_limit_s
    assert f"within {turn.time_limit_s:g} s" in turn.goal
    for name in ("forward", "lower", "tilt"):
        task = get_task(name)
        assert task.time_limit_s == task.seconds
        cfg = env_config(design, task, True, control_period_s=0.25)
        assert cfg.episode_seconds == design.sequence(name).seconds
        assert cfg.control_period_s == 0.25 and cfg.randomize
