"""The GA's evaluation on the table, the local process pool of 2 workers against a Dask
LocalCluster of 2 single-threaded worker processes, in the same run (compiled simulator, one thread
per worker): designs per second of a generation's 32 designs (4 tasks), designs per second in
the GA loop and the cluster's overhead per generation; then Dask's own costs: the compute
time per design on a worker (from the task stream), the round trip of one task and the
scheduler's time per task (many no-op tasks)."""

from __future__ import annotations

import math
import time

import numpy as np
from distributed import get_task_stream

from bench.backends import backend
from codesign.cluster import Cluster, DaskEvaluator
from codesign.ga import GA, GAConfig
from codesign.gene import GeneSpec, random_gene
from codesign.half_graph import half_graph
from codesign.rollouts import DEFAULT_CHUNK_SIZE, EvalConfig, Evaluator
from sim.truss import load_truss

TASKS = ("forward", "turn_left", "lower", "tilt")
POPULATION = GAConfig().population
WORKERS = 2
REPEATS = 2
LOOP_GENERATIONS = 3
NOOP_TASKS = 400
ROUND_TRIPS = 20


class _Counting:
    """An evaluator's calls and chunks, as the GA makes them."""

    def __init__(self, ev: Evaluator) -> None:
        self.ev, self.calls, self.chunks = ev, 0, 0

    def __call__(self, genes, seed, tasks=None):
        self.calls += 1
        self.chunks += math.ceil(len(genes) / self.ev.chunk_size)
        return self.ev(genes, seed, tasks)


def _measure(ev: Evaluator, truss, spec, genes) -> dict:
    """Designs/s on `genes` (median of REPEATS) and the GA loop's seconds per generation."""
    ev(genes[: 2 * WORKERS * ev.chunk_size], np.random.SeedSequence(99))  # start, compile, settle
    times = []
    for r in range(REPEATS):
        t0 = time.perf_counter()
        ev(genes, np.random.SeedSequence(r))
        times.append(time.perf_counter() - t0)
    counting = _Counting(ev)
    ga = GA(truss, spec, GAConfig(population=POPULATION), 0, counting)
    ga.step()
    n0, c0, k0, t0 = ga.evaluations, counting.calls, counting.chunks, time.perf_counter()
    for _ in range(LOOP_GENERATIONS):
        ga.step()
    loop = time.perf_counter() - t0
    return {
        "rate": len(genes) / float(np.median(times)),
        "loop_s": loop / LOOP_GENERATIONS,
        "loop_rate": (ga.evaluations - n0) / loop,
        "calls": (counting.calls - c0) / LOOP_GENERATIONS,
        "chunks": (counting.chunks - k0) / LOOP_GENERATIONS,
        "archive": ga.archive.F.tolist(),
    }


def run() -> list[dict]:
    truss = load_truss("examples/table.json")
    spec = GeneSpec(tasks=TASKS)
    rng = np.random.default_rng(0)
    n_eval = POPULATION - POPULATION // 2
    genes = [random_gene(half_graph(truss), spec, rng) for _ in range(n_eval)]
    cfg = EvalConfig(TASKS)
    with backend("compiled", 1):
        with Evaluator(truss, cfg, workers=WORKERS) as ev:
            pool = _measure(ev, truss, spec, genes)
        with Cluster(f"local:{WORKERS}", dashboard=False) as cl:
            client = cl.client
            with DaskEvaluator(truss, cfg, client) as ev:
                dask = _measure(ev, truss, spec, genes)
                with get_task_stream(client) as ts:
                    ev(genes, np.random.SeedSequence(7))
                busy = sum(
                    t["stop"] - t["start"]
                    for r in ts.data
                    for t in r["startstops"]
                    if t["action"] == "compute"
                )
            trips = []
            for i in range(ROUND_TRIPS):
                t0 = time.perf_counter()
                client.submit(abs, i, pure=False).result()
                trips.append(time.perf_counter() - t0)
            client.gather(client.map(abs, range(50), pure=False))  # warm
            t0 = time.perf_counter()
            client.gather(client.map(abs, range(NOOP_TASKS), pure=False))
            per_task = (time.perf_counter() - t0) / NOOP_TASKS
    assert dask["archive"] == pool["archive"], "the cluster's GA run differs from the pool's"
    overhead = dask["loop_s"] - pool["loop_s"]
    rt = float(np.median(trips))
    model = dask["calls"] * rt + dask["chunks"] * per_task
    detail = f"{n_eval} designs x 4 tasks, chunks of {DEFAULT_CHUNK_SIZE}, median of {REPEATS}"
    return [
        {
            "name": "cluster: designs/s, process pool, 2 workers",
            "value": pool["rate"],
            "unit": "designs/s",
            "detail": detail,
        },
        {
            "name": "cluster: designs/s, LocalCluster, 2 workers",
            "value": dask["rate"],
            "unit": "designs/s",
            "detail": detail,
        },
        {
            "name": "cluster: GA loop designs/s, process pool",
            "value": pool["loop_rate"],
            "unit": "designs/s",
            "detail": f"generations 2-{1 + LOOP_GENERATIONS} of seed 0, {pool['loop_s']:.2f} s "
            "each",
        },
        {
            "name": "cluster: GA loop designs/s, LocalCluster",
            "value": dask["loop_rate"],
            "unit": "designs/s",
            "detail": f"the same generations (same archive), {dask['loop_s']:.2f} s each",
        },
        {
            "name": "cluster: overhead per generation, measured",
            "value": overhead * 1e3,
            "unit": "ms",
            "detail": "Dask loop minus pool loop, per generation (noisy)",
        },
        {
            "name": "cluster: overhead per generation, modelled",
            "value": model * 1e3,
            "unit": "ms",
            "detail": f"{dask['calls']:.1f} evaluations x {rt * 1e3:.1f} ms round trip + "
            f"{dask['chunks']:.1f} chunks x {per_task * 1e3:.2f} ms per task",
        },
        {
            "name": "cluster: compute per design on a worker",
            "value": busy / n_eval * 1e3,
            "unit": "ms",
            "detail": f"{n_eval / busy:.2f} designs/s per busy worker (task stream, 4 tasks)",
        },
        {
            "name": "cluster: scheduler time per task",
            "value": per_task * 1e3,
            "unit": "ms",
            "detail": f"{NOOP_TASKS} no-op tasks on {WORKERS} workers; one task's round trip "
            f"{rt * 1e3:.1f} ms (median of {ROUND_TRIPS})",
        },
    ]


if __name__ == "__main__":
    for row in run():
        print(row)
