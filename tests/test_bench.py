"""The benchmark scripts' arithmetic on hand-made run folders."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from ga_helpers import SMALL, SMALL_PATH

from bench.ga_vs_random import compare
from bench.held_postures import held_objectives
from bench.worlds_choice import main, passed_held
from codesign.gene import Gene
from codesign.refine import constant_patterns
from codesign.rollouts import Evaluator, replay
from codesign.search import SearchConfig, run_search
from codesign.tasks import TASKS, get_task, register_task, turn_task
from sim.jsonio import read_json


def test_ga_vs_random_reads_the_random_run_at_as_many_designs(tmp_path: Path) -> None:
    tasks = ["forward", "turn_left"]
    ga_dir, rnd = tmp_path / "ga", tmp_path / "rnd"
    ga_dir.mkdir()
    rnd.mkdir()
    (ga_dir / "pareto.json").write_text(
        json.dumps(
            {
                "tasks": tasks,
                "truss_hash": "h",
                "chosen": 0,
                "rollouts": 150,
                "members": [{"objectives": {"forward": 0.9, "turn_left": -0.5}}],
            }
        )
    )
    (rnd / "checkpoint.json").write_text(
        json.dumps({"spec": {"tasks": tasks}, "truss_hash": "h", "config": {"random_search": True}})
    )
    lines = [
        {"rollouts": n, "best_ever": {"forward": f, "turn_left": t}}
        for n, f, t in ((100, 0.3, -3.0), (200, 0.5, -0.7), (300, 0.95, -0.1))
    ]
    (rnd / "history.jsonl").write_text("".join(json.dumps(h) + "\n" for h in lines))
    rows, n_ga, n_rand = compare(ga_dir, rnd)
    assert (n_ga, n_rand) == (150, 200)  # the first generation with >= 150 rollouts
    assert [r["random_best"] for r in rows] == [0.5, -0.7]
    assert rows[0]["verdict"] == "beats" and rows[0]["ratio"] == pytest.approx(1.8)
    assert rows[1]["verdict"] == "beats, within resolution"
    (rnd / "history.jsonl").write_text(json.dumps(lines[0]) + "\n")
    with pytest.raises(SystemExit, match="fewer than 150 random rollouts"):
        compare(ga_dir, rnd)


def test_held_objectives_are_per_layout_and_per_held_state() -> None:
    """Row i, column j: layout i holding valve state j (`constant_patterns` order)."""
    S, C = 3, 2
    layouts = [Gene(np.full(4, i), np.zeros((1, S, C), dtype=bool)) for i in range(3)]

    def fake(genes, seed, tasks):  # layout number * 10 + the held state's bits as a number
        return np.array([[g.half[0] * 10 + g.sequences[0, 0] @ [1, 2]] for g in genes], float)

    f = held_objectives(fake, layouts, "lower", 0)
    assert f.shape == (3, 2**C)
    states = constant_patterns(S, C)[:, 0] @ [1, 2]
    assert (f == np.arange(3)[:, None] * 10 + states[None, :]).all()


def test_walk_cycles_loops_the_gait_past_the_sequences_seconds() -> None:
    """The committed forward sequence (24 s) looped for 48 s keeps walking in every cycle."""
    from bench.walk_cycles import cycle_travel

    cycle, rows = cycle_travel("examples/table_design", 48.0)
    assert [round(t) for t, _ in rows] == [round(cycle * c) for c in (1, 2, 3, 4)]
    steps = np.diff([0.0] + [x for _, x in rows])
    # A walk, not a gait that stands once the sequence's 24 s are over (which showed +0.003 m
    # in cycle 3 and nothing after); this one advances 0.38, 0.30, 0.30 and 0.16 m.
    assert (steps > 0.25 * steps[0]).all()


def test_worlds_choice_counts_what_the_front_reaches_in_each_start(tmp_path: Path, capsys) -> None:
    """On a two-start run of the small truss: with K = 0 a member passes where its float64
    nominal replay reaches the floor; more worlds only take members away; held <= passed."""
    fwd = get_task("forward")  # 3 s, with a floor the small truss's first designs reach
    register_task(replace(fwd, name="_wc_forward", seconds=3.0, floor=lambda truss: 0.01))
    register_task(turn_task(90.0, name="_wc_turn", seconds=3.0))
    tasks = ("_wc_forward", "_wc_turn")
    cfg = SearchConfig(
        tasks=tasks, population=6, loop_generations=2, n_steps=2, budget=120, worlds=2
    )
    try:
        with Evaluator(SMALL, cfg.eval_config(1), workers=1) as ev:
            run_search(SMALL, SMALL_PATH, cfg, 1, ev, tmp_path, rrd=False, echo=lambda s: None)
        passing = 0
        for start in ("start1", "start2"):
            n, counts = passed_held(tmp_path / start, [0, 2])
            members = read_json(tmp_path / start / "pareto.json")["members"]
            assert n == len(members) >= 1 and set(counts) == set(tasks)
            for (p0, h0), (p2, h2) in counts.values():
                assert p2 <= p0 and h0 <= p0 and h2 <= p2
            nominal = [  # forward has no stops: its objective is the last frame's
                replay(SMALL, np.array(m["channels"]), m["sequences"][tasks[0]], tasks[0])[1]
                for m in members
            ]
            passing += counts[tasks[0]][0][0]
            assert counts[tasks[0]][0][0] == sum(r["objective"] >= 0.01 for r in nominal)
        assert passing >= 1
        assert main([str(tmp_path), "0", "2"]) == 0
    finally:
        for t in tasks:
            TASKS.pop(t, None)
    out = capsys.readouterr().out
    assert "start1: " in out and "start2: " in out and "K=2: passed/held" in out
