"""The refinement's climb on the committed table design, in the default search's worlds, both
ways in the same run: every candidate sequence run in every world, and hopeless candidates
judged by the nominal world alone (`codesign.rollouts.Evaluator.above`, what `evolve` does).
Prints each way's wall time, the share of candidates cut after the nominal world, and whether
the two climbs agree (they must: the refinement only asks which candidate beats the current
sequence)."""

from __future__ import annotations

import time

import numpy as np

from codesign.gene import Gene
from codesign.half_graph import half_graph
from codesign.refine import refine_sequences
from codesign.rollouts import EvalConfig, Evaluator
from codesign.search import SearchConfig
from codesign.worlds import draw_worlds
from export.design_files import load_design_channels, load_sequences
from sim.truss import Truss

DESIGN = "examples/table_design"
RESTARTS = 16  # random sequences per task, then single-flip rounds
ROUNDS = 1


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
    rows.append(
        {
            "name": "refine: nominal first speed-up",
            "value": rows[0]["value"] / rows[1]["value"],
            "unit": "x",
            "detail": "same climb" if same else "CLIMBS DIFFER",
        }
    )
    if not same:
        raise AssertionError("the refinement climbed differently with the nominal world first")
    return rows
