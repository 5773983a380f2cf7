"""Evaluation of genes: batched rollouts of every task on the batched simulator.

`evaluate_batch` simulates a batch of designs (one Simulator per task, B = batch size, no
Python loop over designs) from the settled standing pose and returns the task objectives.
`Evaluator` splits a population into one contiguous chunk per worker and sends the chunks
through a `concurrent.futures.Executor` (a local process pool by default; any Executor, e.g.
a Dask client's, works). Each chunk gets its own `SeedSequence` child, spawned from the
generation's seed, used only when physics variation is on; the rollouts themselves are
deterministic, so the same seed and worker count always give the same objectives.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import signal
from dataclasses import dataclass, replace

import numpy as np

from codesign.gene import Gene
from codesign.symmetry import half_graph
from codesign.tasks import get_task
from sim import compiled
from sim.engine import Simulator, Trajectory, Variation, rollout, settled_start, warm_up
from sim.truss import Truss

SETTLE_SECONDS = 3.0  # designs with their own contraction settle this long before a task
RECORD_EVERY_S = 0.25  # frame interval of GA rollouts: tasks read the largest tilt and drift,
# so the GA sees the worst moments a replay (0.25 s frames) sees


@dataclass(frozen=True)
class EvalConfig:
    """How a batch is simulated: tasks, float precision and optional physics variation."""

    tasks: tuple[str, ...]
    dtype: str = "float32"
    variation: float = 0.0  # relative spread of friction and mass per design (0 = nominal)


def design_arrays(truss: Truss, genes: list[Gene]) -> tuple[np.ndarray, np.ndarray | None]:
    """Full channel maps (B, E) and contraction settings (B, E) or None of a list of genes."""
    hg = half_graph(truss)
    channels = hg.expand(np.stack([g.half for g in genes]))
    if genes[0].contraction is None:
        return channels, None
    con = hg.expand_beams(np.stack([g.contraction for g in genes]), fill=1)
    return channels, con


def start_pose(truss: Truss, sim: Simulator, contraction: np.ndarray | None) -> np.ndarray | None:
    """Standing pose to start from: the cached settled pose, or each design settled with its
    own contraction settings (their vented lengths differ from the build lengths)."""
    if contraction is None:
        return settled_start(truss)
    sim.reset()
    sim.run(SETTLE_SECONDS)
    return sim.positions


def simulate_task(
    truss: Truss,
    channels: np.ndarray,
    patterns: np.ndarray,
    seconds: float,
    contraction: np.ndarray | None = None,
    variation: Variation | None = None,
    dtype: type = np.float32,
    record_every_s: float | None = None,
) -> Trajectory:
    """Roll out B designs (channels (B, E), patterns (B, S, C)) for `seconds` from standing."""
    sim = Simulator(truss, channels, contraction=contraction, variation=variation, dtype=dtype)
    start = start_pose(truss, sim, contraction)
    sim.reset(start)
    return rollout(sim, patterns, seconds, record_every_s=record_every_s)


def _variation(cfg: EvalConfig, n: int, seed: np.random.SeedSequence | None) -> Variation | None:
    if cfg.variation <= 0 or seed is None:
        return None
    rng = np.random.default_rng(seed)
    lo, hi = 1.0 - cfg.variation, 1.0 + cfg.variation
    return Variation(friction=rng.uniform(lo, hi, n), mass=rng.uniform(lo, hi, n))


def evaluate_batch(
    truss: Truss, genes: list[Gene], cfg: EvalConfig, seed: np.random.SeedSequence | None = None
) -> np.ndarray:
    """Objectives (B, K) of a batch of genes on the K tasks of `cfg` (maximised)."""
    channels, con = design_arrays(truss, genes)
    var = _variation(cfg, len(genes), seed)
    out = np.zeros((len(genes), len(cfg.tasks)))
    for k, name in enumerate(cfg.tasks):
        task = get_task(name)
        patterns = np.stack([g.sequences[k] for g in genes])
        traj = simulate_task(
            truss, channels, patterns, task.seconds, con, var,
            dtype=np.dtype(cfg.dtype).type, record_every_s=RECORD_EVERY_S,
        )  # fmt: skip
        out[:, k] = task.objective(truss, traj)
    return out


def _chunks(n: int, workers: int) -> list[tuple[int, int]]:
    bounds = np.linspace(0, n, min(workers, n) + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def _init_worker(threads: int) -> None:
    """Workers leave Ctrl-C to the parent, which stops the run cleanly, and share the cores:
    each runs the compiled simulator on `threads` threads."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    compiled.set_threads(threads)


class Evaluator:
    """Evaluates populations through an Executor, one chunk per worker."""

    def __init__(
        self,
        truss: Truss,
        cfg: EvalConfig,
        workers: int = 1,
        executor: cf.Executor | None = None,
    ) -> None:
        self.truss = truss
        self.cfg = cfg
        self.workers = max(1, int(workers))
        self._own = executor is None and self.workers > 1
        self.executor = executor
        if self._own:
            # Compile (or load) the kernel once here, so that forked workers inherit it.
            warm_up(np.dtype(cfg.dtype).type)
            threads = max(1, (os.cpu_count() or 1) // self.workers)
            self.executor = cf.ProcessPoolExecutor(
                max_workers=self.workers, initializer=_init_worker, initargs=(threads,)
            )

    def __call__(
        self,
        genes: list[Gene],
        seed: np.random.SeedSequence,
        tasks: tuple[str, ...] | None = None,
    ) -> np.ndarray:
        """Objectives (N, K) of `genes`; `seed` is spawned into one child per chunk. With
        `tasks`, only those tasks are simulated (the genes' sequences must match them)."""
        cfg = self.cfg if tasks is None else replace(self.cfg, tasks=tuple(tasks))
        if not genes:
            return np.zeros((0, len(cfg.tasks)))
        parts = _chunks(len(genes), self.workers)
        kids = seed.spawn(len(parts))
        if self.executor is None:
            res = [evaluate_batch(self.truss, genes[a:b], cfg, s)
                   for (a, b), s in zip(parts, kids, strict=True)]  # fmt: skip
        else:
            futs = [self.executor.submit(evaluate_batch, self.truss, genes[a:b], cfg, s)
                    for (a, b), s in zip(parts, kids, strict=True)]  # fmt: skip
            res = [f.result() for f in futs]
        return np.concatenate(res, axis=0)

    def close(self) -> None:
        """Shut down the process pool if this evaluator made it."""
        if self._own and self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)
            self.executor = None

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def replay(
    truss: Truss,
    channels: np.ndarray,
    pattern: np.ndarray,
    task_name: str,
    seconds: float | None = None,
    contraction: np.ndarray | None = None,
    record_every_s: float = RECORD_EVERY_S,
) -> tuple[Trajectory, dict[str, float]]:
    """Replay one design's task in float64 and return its trajectory and physical measures."""
    task = get_task(task_name)
    con = None if contraction is None else np.asarray(contraction)[None]
    traj = simulate_task(
        truss,
        np.asarray(channels)[None],
        np.asarray(pattern, dtype=bool)[None],
        seconds or task.seconds,
        con,
        dtype=np.float64,
        record_every_s=record_every_s,
    )
    m = task.measure(truss, traj)
    out = {k: float(v[0]) for k, v in m.items()}
    out["objective"] = float(task.objective(truss, traj)[0])
    return traj, out
