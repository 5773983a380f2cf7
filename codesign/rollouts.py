"""Evaluation of genes: batched rollouts of every task on the batched simulator.

`evaluate_batch` simulates a batch of designs (one Simulator per task, B = batch size, no
Python loop over designs) from the settled standing pose and returns the task objectives.
`Evaluator` cuts a population into chunks of a fixed size (`chunk_size`, not the worker
count); chunk i's `SeedSequence` is the generation's seed with i appended to its spawn key
(`chunk_seeds`), used only when physics variation is on. A design's rollout does not depend
on the other designs of its batch, so how the chunks are grouped into batches (all in one
batch in this process, one contiguous group per worker of a local process pool, one Dask
task per chunk in `codesign.cluster`) changes the work, not the objectives: the same seed
gives the same objectives on any executor.

Robust objectives (`EvalConfig.worlds`): every design's task rollout runs in each of the
config's worlds (the nominal one and perturbed ones, `codesign.worlds.draw_worlds`), all in
the same simulator call, and its objective is the worst over them. A fall in any world is
then a fall (a fall scores the task's penalty, below any honest score).
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import signal
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from codesign.gene import Gene
from codesign.half_graph import half_graph
from codesign.tasks import CONTACT_M, Task, get_task, non_leg_nodes, nonleg_clearance
from codesign.worlds import NOMINAL, EpisodeDraw, place
from sim import compiled
from sim.engine import Simulator, Trajectory, Variation, rollout, settled_start, warm_up
from sim.errors import SettingError
from sim.truss import Truss

Request = tuple[list[Gene], np.random.SeedSequence, "tuple[str, ...] | None"]
Job = tuple[list[Gene], "EvalConfig", list[tuple[int, int]], list[np.random.SeedSequence]]
DEFAULT_CHUNK_SIZE = 4  # designs per chunk (docs/cluster.md: why 4)
SETTLE_SECONDS = 3.0  # designs with their own contraction settle this long before a task
RECORD_EVERY_S = 0.25  # frame interval of GA rollouts: tasks read the largest tilt and drift,
# so the GA sees the worst moments a replay (0.25 s frames) sees


@dataclass(frozen=True)
class EvalConfig:
    """How a batch is simulated: tasks, float precision and optional physics variation."""

    tasks: tuple[str, ...]
    dtype: str = "float64"  # what replays use, so a replay equals what the search saw
    variation: float = 0.0  # relative spread of friction and mass per design (0 = nominal)
    worlds: tuple[EpisodeDraw, ...] = (NOMINAL,)  # each rollout runs in all; objective = worst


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
    dtype: type = np.float64,
    record_every_s: float | None = None,
    worlds: tuple[EpisodeDraw, ...] | None = None,
    stop_fallen: bool = False,
) -> Trajectory:
    """Roll out B designs (channels (B, E), patterns (B, S, C)) for `seconds` from standing.
    With `worlds` (W of them), every design runs in each: row b * W + w of the trajectory is
    design b in world w (its friction and speed multiplied into `variation`, its start pose
    turned and moved). With `stop_fallen`, a design stops stepping, in all its worlds, at the
    first row end after a non-leg joint of it touched the ground in one of them: that is a
    fall whatever follows (the touch counts at every end of the rollout, `fallen_rule`), so
    its objectives are already decided, though its later frames are not simulated."""
    channels, patterns = np.asarray(channels), np.asarray(patterns, dtype=bool)
    if worlds is not None:
        W = len(worlds)
        channels, patterns = np.repeat(channels, W, axis=0), np.repeat(patterns, W, axis=0)
        contraction = None if contraction is None else np.repeat(contraction, W, axis=0)
        B = len(channels)
        var = variation or Variation()
        variation = Variation(
            **{
                n: np.repeat(
                    np.broadcast_to(np.asarray(getattr(var, n), dtype=np.float64), (B // W,)), W
                )
                * np.tile([getattr(w, n) for w in worlds], B // W)
                for n in ("friction", "stiffness", "speed", "mass")
            }
        )
    sim = Simulator(truss, channels, contraction=contraction, variation=variation, dtype=dtype)
    start = start_pose(truss, sim, contraction)
    if worlds is not None and any(w.yaw_deg or any(w.offset_m) for w in worlds):
        poses = np.broadcast_to(start, (len(channels), truss.n_nodes, 3))
        start = np.stack(
            [place(p, worlds[i % W].yaw_deg, worlds[i % W].offset_m) for i, p in enumerate(poses)]
        )
    sim.reset(start)
    W = 1 if worlds is None else len(worlds)

    def touched(cur: Simulator, rows: np.ndarray) -> np.ndarray:
        design = rows // W
        contact = nonleg_clearance(truss, cur.z_min.T.astype(np.float64)) < CONTACT_M
        return np.isin(design, design[contact])

    settled = touched if stop_fallen and len(non_leg_nodes(truss)) else None
    return rollout(sim, patterns, seconds, record_every_s=record_every_s, settled=settled)


def _variation(
    cfg: EvalConfig, sizes: list[int], seeds: list[np.random.SeedSequence | None]
) -> Variation | None:
    """Friction and mass factors of a batch made of chunks of `sizes`, each chunk's drawn
    from its own seed; None when variation is off."""
    if cfg.variation <= 0 or any(s is None for s in seeds):
        return None
    lo, hi = 1.0 - cfg.variation, 1.0 + cfg.variation
    fr, ma = [], []
    for n, seed in zip(sizes, seeds, strict=True):
        rng = np.random.default_rng(seed)
        fr.append(rng.uniform(lo, hi, n))
        ma.append(rng.uniform(lo, hi, n))
    return Variation(friction=np.concatenate(fr), mass=np.concatenate(ma))


def evaluate_chunks(
    truss: Truss,
    genes: list[Gene],
    cfg: EvalConfig,
    sizes: list[int],
    seeds: list[np.random.SeedSequence | None],
    task_defs: Mapping[str, Task] | None = None,
) -> np.ndarray:
    """Objectives (B, K) of consecutive chunks of genes (`sizes`, summing to B) simulated
    as one batch, each chunk's physics variation drawn from its own seed. Tasks are looked
    up in `task_defs` first, then among the registered ones."""
    channels, con = design_arrays(truss, genes)
    var = _variation(cfg, sizes, seeds)
    out = np.zeros((len(genes), len(cfg.tasks)))
    for k, name in enumerate(cfg.tasks):
        task = task_defs[name] if task_defs and name in task_defs else get_task(name)
        patterns = np.stack([g.sequences[k] for g in genes])
        traj = simulate_task(
            truss,
            channels,
            patterns,
            task.seconds,
            con,
            var,
            dtype=np.dtype(cfg.dtype).type,
            record_every_s=RECORD_EVERY_S,
            worlds=cfg.worlds,
            stop_fallen=True,
        )
        out[:, k] = worst_over_worlds(task, truss, traj, len(cfg.worlds))
    return out


def worst_over_worlds(task: Task, truss: Truss, traj: Trajectory, n_worlds: int) -> np.ndarray:
    """Objective (B,) of B designs each rolled out in `n_worlds` worlds (trajectory rows
    b * n_worlds + w): the task's fall penalty if it fell in any world, else its worst
    honest score (an honest score may lie below the penalty: a tilted lowering's cost).
    For a task that `stops`, the best over its stops of that (`stop_objectives`)."""
    return stop_objectives(task, truss, traj, n_worlds)[1].max(axis=0)


def stop_frames(task: Task, traj: Trajectory) -> np.ndarray:
    """Frame indices at which the task's sequence may end: the last frame, and for a task that
    `stops` every frame that ends a pattern row (a multiple of `traj.step_s`) before it."""
    last = len(traj.times) - 1
    if not task.stops or traj.step_s is None:
        return np.array([last])
    rows = np.asarray(traj.times) / traj.step_s
    ends = np.flatnonzero((np.abs(rows - np.round(rows)) < 1e-6) & (rows > 0.5))
    return np.union1d(ends, [last])


def stop_objectives(
    task: Task, truss: Truss, traj: Trajectory, n_worlds: int
) -> tuple[np.ndarray, np.ndarray]:
    """(times (K,), objectives (K, B)): at each of the task's stops (`stop_frames`), the
    objective of B designs in `n_worlds` worlds each had their rollouts ended there, a fall
    in any world a fall. The stop is one for all worlds: an open-loop sequence cannot know
    which world it is in."""
    frames = stop_frames(task, traj)
    out = np.empty((len(frames), len(traj.z_min) // n_worlds))
    for i, m in enumerate(task.measure_at(truss, traj, [int(f) for f in frames])):
        fallen = np.asarray(m["fallen"]).reshape(-1, n_worlds).any(axis=1)
        worst = np.asarray(m["score"]).reshape(-1, n_worlds).min(axis=1)
        out[i] = np.where(fallen, -task.fall_penalty, worst)
    return np.asarray(traj.times)[frames], out


def sequence_seconds(
    truss: Truss,
    channels: np.ndarray,
    pattern: np.ndarray,
    task_name: str,
    worlds: tuple[EpisodeDraw, ...] = (NOMINAL,),
    contraction: np.ndarray | None = None,
) -> float:
    """How long one design's sequence of `task_name` plays: the task's seconds, or for a task
    that `stops` the stop with the best objective over `worlds` (the search's own worlds, so
    that the saved sequence is the one the search scored), the earliest of equals."""
    task = get_task(task_name)
    if not task.stops:
        return float(task.seconds)
    traj = simulate_task(
        truss,
        np.asarray(channels)[None],
        np.asarray(pattern, dtype=bool)[None],
        task.seconds,
        None if contraction is None else np.asarray(contraction)[None],
        dtype=np.float64,
        record_every_s=RECORD_EVERY_S,
        worlds=worlds,
    )
    times, obj = stop_objectives(task, truss, traj, len(worlds))
    return float(times[int(np.argmax(obj[:, 0]))])


def evaluate_batch(
    truss: Truss, genes: list[Gene], cfg: EvalConfig, seed: np.random.SeedSequence | None = None
) -> np.ndarray:
    """Objectives (B, K) of a batch of genes on the K tasks of `cfg` (maximised)."""
    return evaluate_chunks(truss, genes, cfg, [len(genes)], [seed])


def chunk_bounds(n: int, size: int) -> list[tuple[int, int]]:
    """(start, stop) of consecutive chunks of `size` designs covering n (the last shorter)."""
    size = max(1, int(size))
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def chunk_seeds(seed: np.random.SeedSequence, n: int) -> list[np.random.SeedSequence]:
    """The seeds of chunks 0..n-1: `seed` with the chunk index appended to its spawn key
    (what `seed.spawn(n)` gives a fresh seed, without spawn's counter: the same seed object
    gives the same chunk seeds every time)."""
    return [
        np.random.SeedSequence(
            seed.entropy, spawn_key=(*seed.spawn_key, i), pool_size=seed.pool_size
        )
        for i in range(n)
    ]


def _groups(n_chunks: int, workers: int) -> list[tuple[int, int]]:
    """Chunk index ranges, one contiguous range per worker (fewer when chunks are few)."""
    bounds = np.linspace(0, n_chunks, min(workers, n_chunks) + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def _init_worker(threads: int) -> None:
    """Workers leave Ctrl-C to the parent, which stops the run cleanly, and share the cores:
    each runs the compiled simulator on `threads` threads."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    compiled.set_threads(threads)


class Evaluator:
    """Evaluates populations in chunks of `chunk_size` designs: all in one batch in this
    process (one worker), or one contiguous group of chunks per worker of an Executor (a
    local process pool of `workers` by default)."""

    def __init__(
        self,
        truss: Truss,
        cfg: EvalConfig,
        workers: int = 1,
        executor: cf.Executor | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
    ) -> None:
        if int(chunk_size) < 1:
            raise SettingError(f"chunk size {chunk_size}: at least 1")
        self.truss = truss
        self.cfg = cfg
        self.chunk_size = int(chunk_size)
        self.workers = max(1, int(workers))
        self._own = executor is None and self.workers > 1
        self.cut = 0  # designs `above` judged by the first world alone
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
        """Objectives (N, K) of `genes`; chunk i is seeded by `chunk_seeds(seed, ...)[i]`.
        With `tasks`, only those tasks are simulated (the genes' sequences must match them)."""
        return self.many([(genes, seed, tasks)])[0]

    def above(
        self, genes: list[Gene], seed: np.random.SeedSequence, task: str, bar: float
    ) -> np.ndarray:
        """Objectives (N, 1) of `genes` on `task` where they beat `bar`; elsewhere a bound
        <= bar. Every design runs in the first of the config's worlds (the nominal one)
        first, and only those whose objective there could beat `bar` run in all of them:
        the worst over the worlds is at most the first world's objective (a fall in any
        world scores the fall penalty, so at most that or the penalty). A caller that only
        asks which designs beat `bar`, and by how much (the refinement's climb), gets the
        answers of `__call__` for about a fifth of the work on those that cannot. With
        physics variation the two stages would draw different variations, so every design
        runs in every world."""
        if self.cfg.variation > 0 or len(self.cfg.worlds) < 2:
            return self.many([(genes, seed, (task,))])[0]
        first = self.many([(genes, seed, (task,))], n_worlds=1)[0][:, 0]
        out = np.maximum(first, -get_task(task).fall_penalty)[:, None]
        rows = np.flatnonzero(out[:, 0] > bar)
        self.cut += len(genes) - len(rows)
        if len(rows):
            out[rows] = self.many([([genes[i] for i in rows], seed, (task,))])[0]
        return out

    def many(self, requests: list[Request], n_worlds: int | None = None) -> list[np.ndarray]:
        """The objectives of several requests (genes, seed, tasks), as `__call__` gives each,
        with every chunk of all of them in flight at once: the workers never wait for one
        request's slowest chunk before starting the next. With `n_worlds`, only the config's
        first n worlds."""
        jobs: list[Job] = []
        base = (
            self.cfg if n_worlds is None else replace(self.cfg, worlds=self.cfg.worlds[:n_worlds])
        )
        for genes, seed, tasks in requests:
            cfg = base if tasks is None else replace(base, tasks=tuple(tasks))
            parts = chunk_bounds(len(genes), self.chunk_size)
            jobs.append((genes, cfg, parts, chunk_seeds(seed, len(parts))))
        todo = [j for j in jobs if j[0]]
        done = iter(self._run(todo) if todo else [])
        return [
            np.concatenate(next(done), axis=0) if genes else np.zeros((0, len(cfg.tasks)))
            for genes, cfg, _, _ in jobs
        ]

    def _run(self, jobs: list[Job]) -> list[list[np.ndarray]]:
        """Per job (genes, config, chunk bounds, chunk seeds), the objectives of its chunks
        in order; one contiguous group of a job's chunks per worker."""
        if self.executor is None:
            return [
                [evaluate_chunks(self.truss, genes, cfg, [b - a for a, b in parts], seeds)]
                for genes, cfg, parts, seeds in jobs
            ]
        futs: list[list[cf.Future]] = []
        try:
            for genes, cfg, parts, seeds in jobs:
                sizes = [b - a for a, b in parts]
                futs.append([])
                for i, j in _groups(len(parts), self.workers):
                    a, b = parts[i][0], parts[j - 1][1]
                    futs[-1].append(
                        self.executor.submit(
                            evaluate_chunks, self.truss, genes[a:b], cfg, sizes[i:j], seeds[i:j]
                        )
                    )
            return [[f.result() for f in fs] for fs in futs]
        except BaseException:
            for fs in futs:
                for f in fs:
                    f.cancel()
            raise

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
