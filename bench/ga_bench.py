"""GA throughput on the table with the four tasks, both simulator backends in the same run:
designs evaluated per second at the default population for 1 and 2 worker processes (and,
compiled, one process on every core's thread), and designs per second in the GA loop."""

from __future__ import annotations

import os
import time

import numpy as np

from bench.backends import backend, plural
from codesign.ga import GA, GAConfig
from codesign.gene import GeneSpec, random_gene
from codesign.half_graph import half_graph
from codesign.rollouts import EvalConfig, Evaluator
from codesign.tasks import get_task
from sim.truss import load_truss

TASKS = ("forward", "turn_left", "lower", "tilt")
POPULATION = GAConfig().population  # the evolve default; a generation evaluates half of it
REPEATS = 2
LOOP_GENERATIONS = 5


def run() -> list[dict]:
    truss = load_truss("examples/table.json")
    hg = half_graph(truss)
    spec = GeneSpec(tasks=TASKS)
    rng = np.random.default_rng(0)
    n_eval = POPULATION - POPULATION // 2
    genes = [random_gene(hg, spec, rng) for _ in range(n_eval)]
    # GA bookkeeping per generation (mutation, tournament, survival) without simulation.
    ga = GA(
        truss,
        spec,
        GAConfig(population=POPULATION),
        0,
        lambda g, s, tasks=TASKS: np.random.default_rng(len(g)).random((len(g), len(tasks))),
    )
    ga.step()
    t0 = time.perf_counter()
    for _ in range(3):
        ga.step()
    overhead = (time.perf_counter() - t0) / 3
    sim_s = sum(get_task(t).seconds for t in TASKS)
    out = []
    rates: dict[tuple, float] = {}
    cores = os.cpu_count() or 1
    # (backend, worker processes, compiled threads per process)
    setups = [
        ("numpy", 1, None),
        ("numpy", 2, None),
        ("compiled", 1, 1),
        ("compiled", 1, cores),
        ("compiled", 2, 1),
    ]
    for name, workers, threads in setups:
        with backend(name, threads), Evaluator(truss, EvalConfig(TASKS), workers=workers) as ev:
            ev(genes[: 2 * workers], np.random.SeedSequence(0))  # start the pool, settle poses
            times = []
            for r in range(REPEATS):
                t0 = time.perf_counter()
                ev(genes, np.random.SeedSequence(r))
                times.append(time.perf_counter() - t0)
        t = float(np.median(times))
        rates[(name, workers, threads)] = n_eval / t
        setup = plural(workers, "worker")
        setup += "" if threads is None else f" x {plural(threads, 'thread')}"
        out.append(
            {
                "name": f"ga table designs/s, {name}, {setup}",
                "value": n_eval / t,
                "unit": "designs/s",
                "detail": f"{n_eval} designs x {sim_s:g} s simulated (4 tasks, nominal world, "
                f"{EvalConfig(TASKS).dtype}), "
                f"median of {REPEATS}; {60.0 / (t + overhead):.1f} generations/min "
                f"with the GA's {overhead * 1e3:.0f} ms",
            }
        )
    best = max(rates[("compiled", 2, 1)], rates[("compiled", 1, cores)])
    out.append(
        {
            "name": "ga table designs/s, compiled / numpy, 2 workers",
            "value": rates[("compiled", 2, 1)] / rates[("numpy", 2, None)],
            "unit": "x",
            "detail": f"2 processes x 1 thread {rates[('compiled', 2, 1)]:.1f} vs 1 process x "
            f"{cores} threads {rates[('compiled', 1, cores)]:.1f} designs/s "
            f"(best {best:.1f})",
        }
    )
    # The GA loop itself: children whose mutation changed one task's sequence reuse the
    # other tasks' remembered objectives, so a generation simulates fewer rollouts.
    loop = {}
    for name in ("numpy", "compiled"):
        with backend(name, 1), Evaluator(truss, EvalConfig(TASKS), workers=2) as ev:
            ga = GA(truss, spec, GAConfig(population=POPULATION), 0, ev)
            ga.step()
            n0, r0, t0 = ga.evaluations, ga.rollouts, time.perf_counter()
            for _ in range(LOOP_GENERATIONS):
                ga.step()
            t = time.perf_counter() - t0
        n, r = ga.evaluations - n0, ga.rollouts - r0
        loop[name] = n / t
        out.append(
            {
                "name": f"ga table designs/s in the GA loop, {name}, 2 workers",
                "value": n / t,
                "unit": "designs/s",
                "detail": f"generations 2-{1 + LOOP_GENERATIONS} of a seed-0 run: {n} designs, "
                f"{r} task rollouts ({r / (4 * n):.0%} of 4 per design), "
                f"{60 * LOOP_GENERATIONS / t:.1f} generations/min",
            }
        )
    out.append(
        {
            "name": "ga table GA loop, compiled / numpy",
            "value": loop["compiled"] / loop["numpy"],
            "unit": "x",
            "detail": "same population, seed and generations",
        }
    )
    return out


if __name__ == "__main__":
    for row in run():
        print(row)
