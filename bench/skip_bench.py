"""Work the search skips without changing its results, each both ways in the same run, in the
default search's worlds on the table:

- the refinement's climb on the committed design: every candidate sequence run in every
  world, and hopeless candidates judged by the nominal world alone
  (`codesign.rollouts.Evaluator.above`, what `evolve` does); each way's wall time, the
  candidates cut, and whether the two climbs agree (they must);
- a generation's evaluation of random designs (the kind of a first generation and of a loop
  refresh), with and without stopping the designs that touched the ground
  (`simulate_task(stop_fallen=True)`, what `evolve` does); each way's wall time and whether
  the objectives agree (they must)."""

from __future__ import annotations

import time

import numpy as np

from codesign.gene import Gene, GeneSpec, random_gene
from codesign.half_graph import half_graph
from codesign.refine import refine_sequences
from codesign.rollouts import (
    RECORD_EVERY_S,
    EvalConfig,
    Evaluator,
    design_arrays,
    simulate_task,
    worst_over_worlds,
)
from codesign.search import SearchConfig
from codesign.tasks import get_task
from codesign.worlds import draw_worlds
from export.design_files import load_design_channels, load_sequences
from sim.truss import Truss

DESIGN = "examples/table_design"
RESTARTS = 16  # random sequences per task, then single-flip rounds
ROUNDS = 1
RANDOM_DESIGNS = 32


def committed_gene(tasks: tuple[str, ...]) -> tuple[Truss, Gene]:
    """The committed design's truss, and its channels (on the half graph) and sequences as
    a gene."""
    truss, cmap, _ = load_design_channels(DESIGN)
    seqs = load_sequences(f"{DESIGN}/sequences.json", truss, cmap)
    pattern = np.stack([np.asarray(seqs[t].pattern, dtype=bool) for t in tasks])
    return truss, Gene(np.asarray(cmap.channels)[half_graph(truss).reps], pattern)


def run() -> list[dict]:
    cfg = SearchConfig()
    tasks = cfg.tasks
    truss, gene = committed_gene(tasks)
    with Evaluator(truss, EvalConfig(tasks, worlds=draw_worlds(0, cfg.worlds)), workers=2) as ev:
        seed = np.random.SeedSequence(0)
        F = np.array(
            [
                ev([Gene(gene.half, gene.sequences[k : k + 1])], seed, (t,))[0, 0]
                for k, t in enumerate(tasks)
            ]
        )
        out, rows = [], []
        for name, evaluate in (
            ("every world", lambda genes, s, ts: ev(genes, s, ts)),
            ("nominal first", ev),
        ):
            cut = ev.cut
            t0 = time.perf_counter()
            res = refine_sequences(
                gene,
                F,
                tasks,
                evaluate,
                0,
                rounds=ROUNDS,
                restarts=RESTARTS,
                mirror_pairs=truss.mirror_pairs,
            )
            wall = time.perf_counter() - t0
            out.append(res)
            n = res[2]
            rows.append(
                {
                    "name": f"refine committed design: {name}",
                    "value": wall,
                    "unit": "s",
                    "detail": f"{n} candidates, {ev.cut - cut} judged by the nominal world alone",
                }
            )
    (a, fa, na, la), (b, fb, nb, lb) = out
    same = np.array_equal(a.sequences, b.sequences) and np.array_equal(fa, fb) and la == lb
    rows.append(speed_up(rows, "refine: nominal first", same, "climb"))
    return rows + fall_rows(truss, tasks, draw_worlds(0, cfg.worlds))


def speed_up(rows: list[dict], name: str, same: bool, what: str) -> dict:
    """The row of the first way's time over the second's; refuses results that differ."""
    if not same:
        raise AssertionError(f"{name}: the two ways gave different {what}s")
    return {
        "name": f"{name} speed-up",
        "value": rows[-2]["value"] / rows[-1]["value"],
        "unit": "x",
        "detail": f"same {what}",
    }


def fall_rows(truss: Truss, tasks: tuple[str, ...], worlds) -> list[dict]:
    """Random designs' objectives on every task, rolled out to the end and stopped at a
    touch of the ground, one process."""
    rng = np.random.default_rng(0)
    genes = [
        random_gene(half_graph(truss), GeneSpec(tasks=tasks), rng) for _ in range(RANDOM_DESIGNS)
    ]
    channels, _ = design_arrays(truss, genes)
    rows, got = [], []
    for stop in (False, True):
        t0 = time.perf_counter()
        F = []
        for k, name in enumerate(tasks):
            task = get_task(name)
            pattern = np.stack([g.sequences[k] for g in genes])
            traj = simulate_task(
                truss,
                channels,
                pattern,
                task.seconds,
                record_every_s=RECORD_EVERY_S,
                worlds=worlds,
                stop_fallen=stop,
            )
            F.append(worst_over_worlds(task, truss, traj, len(worlds)))
        got.append(np.stack(F, axis=1))
        fell = int((got[-1] == -np.array([get_task(t).fall_penalty for t in tasks])).sum())
        rows.append(
            {
                "name": f"{RANDOM_DESIGNS} random designs: {'stop at a touch' if stop else 'to the end'}",
                "value": time.perf_counter() - t0,
                "unit": "s",
                "detail": f"{fell} of {got[-1].size} rollouts fall",
            }
        )
    rows.append(
        speed_up(rows, "random designs: stop at a touch", np.array_equal(*got), "objective")
    )
    return rows
