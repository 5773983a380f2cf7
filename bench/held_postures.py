"""How rare a layout that can hold a posture is: random buildable layouts of a truss, each
trying every held valve state on the posture tasks.

    python -m bench.held_postures [--truss PATH] [--layouts N] [--seed S]

N random layouts (`GA.random_genes` from the seed: random channels and contraction
settings, as the GA's first generation draws them) each play every one of the 2^C held
valve states on every posture task (`Task.pose`: lower, tilt), in the nominal world and
over the search's worlds (`SearchConfig` defaults drawn from the seed: the objective is the
worst). Prints per task the share of layouts whose best held state reaches the task's floor
(nominal and robust) and with how many held states on average, the share reaching every
posture floor at once, and the quantiles of the best held objective. The triage
(`refine.screen_held`) asks the same of the GA's front.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from codesign.ga import GA
from codesign.gene import Gene
from codesign.refine import TaskEvaluate, constant_patterns
from codesign.rollouts import EvalConfig, Evaluator
from codesign.search import SearchConfig
from codesign.tasks import get_task
from sim.truss import load_truss


def held_objectives(ev: TaskEvaluate, genes: list[Gene], task: str, seed: int) -> np.ndarray:
    """Each layout's objective with each held valve state (N, 2^C) on one task."""
    S, C = genes[0].sequences.shape[1:]
    held = constant_patterns(S, C)
    batch = [Gene(g.half, h[None], g.contraction) for g in genes for h in held]
    f = ev(batch, np.random.SeedSequence(seed), (task,))[:, 0]
    return f.reshape(len(genes), len(held))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--truss", default="examples/table.json")
    ap.add_argument("--layouts", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    truss = load_truss(a.truss)
    cfg = SearchConfig()
    poses = [t for t in cfg.tasks if get_task(t).pose]
    ga = GA(truss, cfg.gene_spec(), cfg.ga_config(), a.seed, lambda *x: None)
    genes = ga.random_genes(a.layouts)
    t0 = time.perf_counter()
    for label, ec in (
        ("nominal", EvalConfig(cfg.tasks)),
        (f"worst of {cfg.worlds + 1} worlds", cfg.eval_config(a.seed)),
    ):
        with Evaluator(truss, ec, workers=2) as ev:
            every = np.ones(len(genes), dtype=bool)
            for t in poses:
                f = held_objectives(ev, genes, t, a.seed)
                floor = get_task(t).floor_for(truss)
                best, n_states = f.max(axis=1), (f >= floor).sum(axis=1)
                every &= best >= floor
                q = np.quantile(best, [0.5, 0.9, 1.0])
                able = n_states[n_states > 0]
                states = f"{able.mean():.1f}" if len(able) else "-"
                print(
                    f"{label:18s} {t:6s} floor {floor:+.3f}: {np.mean(best >= floor):5.1%} of "
                    f"{len(genes)} layouts reach it (with {states} of {f.shape[1]} held states "
                    f"on average); best held objective median {q[0]:+.3f}, 90th percentile "
                    f"{q[1]:+.3f}, max {q[2]:+.3f}",
                    flush=True,
                )
            print(f"{label:18s} every posture floor: {np.mean(every):5.1%}", flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
