"""The benchmark scripts' arithmetic on hand-made run folders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench.ga_vs_random import compare
from bench.held_postures import held_objectives
from codesign.gene import Gene
from codesign.refine import constant_patterns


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
