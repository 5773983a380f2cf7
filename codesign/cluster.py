"""Evaluation on a Dask cluster: `truss-codesign evolve ... --scheduler ADDRESS`.

`--scheduler tcp://HOST:PORT` uses a running `dask scheduler` and the `dask worker`s connected
to it; `--scheduler local:N` starts a `distributed.LocalCluster` of N single-threaded worker
processes on this machine (loopback only), for Dask's dashboard on one machine.

`DaskEvaluator` is an `Evaluator` that sends one Dask task per chunk (the chunks and their
seeds are `Evaluator`'s, so the objectives are those of a local run). The truss, the
evaluation config and the definitions of its tasks travel to the workers once, scattered to
every worker when the evaluator is made; a chunk's task carries only its genes, task names and
seed. A worker runs the compiled simulator on one thread per Dask thread.

Before any work `check_workers` asks every worker (`client.run`) for its project version and
its hash of the truss (rebuilt from the truss document by the worker's own code) and refuses
the run, naming the worker, when either differs from this process's; a worker that joins
later makes the same check on its first chunk.

Faults: the scheduler reschedules the chunks of a worker that dies (no result changes: a
chunk's result depends only on its genes and seed); when the last worker holding the
scattered context died, the evaluation scatters it again and resubmits its chunks. When the
connection to the scheduler is lost the evaluation raises `ClusterLost`; Ctrl-C
(KeyboardInterrupt) cancels the outstanding futures before it propagates.

dask is imported only when a cluster is asked for (`pip install '.[cluster]'`).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np

from codesign.gene import Gene
from codesign.rollouts import (
    DEFAULT_CHUNK_SIZE,
    EvalConfig,
    Evaluator,
    Job,
    evaluate_chunks,
)
from codesign.tasks import Task, get_task
from sim import compiled
from sim.errors import SettingError, TrussError
from sim.truss import Truss, truss_from_dict, truss_to_dict

PACKAGE = "truss-toolkit"
LOCAL_HOST = "127.0.0.1"  # a local:N cluster listens on loopback only
LOCAL_DASHBOARD = f"{LOCAL_HOST}:8787"
POLL_S = 0.25  # how often a waiting evaluation checks that the scheduler is still there
RESCATTERS = 3  # times an evaluation scatters the run's context again when it was lost


class ClusterError(TrussError, OSError):
    """The cluster cannot run this evaluation (the message is one line for the user)."""


class ClusterLost(ClusterError):
    """The connection to the scheduler was lost during an evaluation."""


class WorkerMismatch(ClusterError):
    """A worker runs another project version or hashes the truss differently."""


def project_version() -> str:
    """The installed truss toolkit's version ("not installed" without its metadata)."""
    try:
        return importlib.metadata.version(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


@dataclass(frozen=True)
class Scheduler:
    """A parsed `--scheduler`: a scheduler's address, or a local cluster of N workers."""

    address: str | None  # tcp://HOST:PORT (or tls://); None for local:N
    local_workers: int = 0


def parse_scheduler(text: str) -> Scheduler:
    """`tcp://HOST:PORT` (or `tls://HOST:PORT`) or `local:N`; SettingError otherwise."""
    t = text.strip()
    usage = f"--scheduler {text!r}: expected tcp://HOST:PORT of a Dask scheduler or local:N"
    if t.startswith("local:"):
        n = t[len("local:") :]
        if not n.isdigit() or int(n) < 1:
            raise SettingError(f"{usage} (N >= 1 worker processes)")
        return Scheduler(None, int(n))
    scheme, sep, rest = t.partition("://")
    host, colon, port = rest.rpartition(":")
    if sep and scheme in ("tcp", "tls") and colon and host and port.isdigit():
        if 0 < int(port) < 65536:
            return Scheduler(t)
    raise SettingError(usage)


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ClusterError(
            "--scheduler needs Dask on this machine and every worker: pip install '.[cluster]'"
        ) from None
    return distributed


class Cluster:
    """A Dask client of a scheduler, and the LocalCluster it started for `local:N`.

    `timeout` (seconds) bounds connecting and reconnecting to the scheduler and waiting for
    the first worker (Dask's `distributed.comm.timeouts.connect` when None). Use it as a
    context manager: leaving it closes the client and a local cluster."""

    def __init__(
        self, scheduler: Scheduler | str, timeout: float | None = None, dashboard: bool = True
    ) -> None:
        distributed = _distributed()
        import dask

        self.scheduler = parse_scheduler(scheduler) if isinstance(scheduler, str) else scheduler
        if timeout is None:
            timeout = dask.utils.parse_timedelta(
                dask.config.get("distributed.comm.timeouts.connect"), "s"
            )
        self.timeout = float(timeout)
        self.local = None
        self.client = None
        if self.scheduler.address is None:
            board = dashboard and importlib.util.find_spec("bokeh") is not None
            with warnings.catch_warnings():  # 8787 taken: Dask takes another port, describe() says
                warnings.simplefilter("ignore", UserWarning)
                self.local = distributed.LocalCluster(
                    n_workers=self.scheduler.local_workers,
                    processes=True,
                    threads_per_worker=1,
                    host=LOCAL_HOST,
                    dashboard_address=LOCAL_DASHBOARD if board else None,
                    silence_logs=logging.ERROR,
                )
            self.address = self.local.scheduler_address
        else:
            self.address = self.scheduler.address
        try:
            self.client = distributed.Client(
                self.address, timeout=self.timeout, set_as_default=False
            )
            n = self.scheduler.local_workers or 1
            self.client.wait_for_workers(n, timeout=self.timeout)
        except (OSError, TimeoutError) as e:
            self.close()
            if self.client is None:
                raise ClusterError(
                    f"--scheduler {self.address}: no Dask scheduler answers "
                    f"there ({' '.join(str(e).split())})"
                ) from None
            raise ClusterError(
                f"--scheduler {self.address}: no worker connected within "
                f"{self.timeout:g} s (start one with: dask worker "
                f"{self.address})"
            ) from None

    @property
    def workers(self) -> list[str]:
        """Addresses of the workers connected now."""
        return sorted(self.client.scheduler_info(n_workers=-1)["workers"])

    @property
    def dashboard(self) -> str | None:
        """The dashboard's address of a local cluster (None without bokeh)."""
        if self.local is None or importlib.util.find_spec("bokeh") is None:
            return None  # a remote scheduler's is its own business; no pages without bokeh
        return self.client.dashboard_link

    def describe(self) -> str:
        """One line: where evaluation runs."""
        kind = "local Dask cluster" if self.local is not None else "Dask scheduler"
        n = len(self.workers)
        board = self.dashboard
        return (
            f"evaluating on the {kind} {self.address} ({n} worker{'s' * (n != 1)}"
            f"{f'; dashboard {board}' if board else ''})"
        )

    def close(self) -> None:
        """Close the client and the local cluster (if this made one)."""
        if self.client is not None:
            if self.client.status != "running":  # lost: Dask logs its reconnection's end
                for name in ("distributed.client", "distributed.utils"):
                    logging.getLogger(name).setLevel(logging.CRITICAL)
            try:
                self.client.close(timeout=5)
            except Exception:  # a lost scheduler: nothing left to close cleanly
                pass
        if self.local is not None:
            self.local.close(timeout=10)
            self.local = None

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def worker_identity(truss_doc: dict) -> dict:
    """The calling worker's project version and its own hash of the truss document."""
    return {"version": project_version(), "truss_hash": truss_from_dict(truss_doc).hash}


def check_workers(client, truss: Truss) -> int:
    """Refuse (WorkerMismatch, naming each worker) when a worker runs another project
    version, cannot import the toolkit, or hashes `truss` otherwise; returns the number of
    workers checked."""
    want = {"version": project_version(), "truss_hash": truss.hash}
    got = client.run(worker_identity, truss_to_dict(truss), on_error="return")
    bad = []
    for addr, r in sorted(got.items()):
        if isinstance(r, BaseException):
            bad.append(
                f"{addr} cannot run the truss toolkit ({type(r).__name__}: {r}; "
                "pip install '.[cluster]' there)"
            )
        elif r["version"] != want["version"]:
            bad.append(f"{addr} runs truss-toolkit {r['version']}, this run {want['version']}")
        elif r["truss_hash"] != want["truss_hash"]:
            bad.append(
                f"{addr} hashes the truss {r['truss_hash']}, this run "
                f"{want['truss_hash']} (another version of the truss code)"
            )
    if bad:
        raise WorkerMismatch("refusing worker " + "; worker ".join(bad))
    return len(got)


@dataclass(frozen=True)
class _Context:
    """What every chunk of a run shares, scattered to the workers once."""

    truss: Truss
    truss_hash: str
    cfg: EvalConfig
    tasks: dict[str, Task]  # the run's task definitions, so workers need not register them
    version: str


_VERIFIED: set[tuple[str, str]] = set()  # (version, truss hash) this worker process checked


def _verify_here(ctx: _Context) -> None:
    key = (ctx.version, ctx.truss_hash)
    if key in _VERIFIED:
        return
    mine = worker_identity(truss_to_dict(ctx.truss))
    if mine != {"version": ctx.version, "truss_hash": ctx.truss_hash}:
        from distributed import get_worker

        raise WorkerMismatch(
            f"refusing worker {get_worker().address}: it runs truss-toolkit "
            f"{mine['version']} and hashes the truss {mine['truss_hash']}, "
            f"this run {ctx.version} and {ctx.truss_hash}"
        )
    _VERIFIED.add(key)


def evaluate_chunk(
    ctx: _Context,
    genes: list[Gene],
    tasks: tuple[str, ...],
    seed: np.random.SeedSequence,
    n_worlds: int,
) -> np.ndarray:
    """One chunk's objectives on a worker: its tasks from the run's scattered definitions,
    in the first `n_worlds` of the run's worlds, the compiled simulator on this Dask thread
    alone."""
    compiled.set_threads(1)  # numba's thread count is per calling thread
    _verify_here(ctx)
    cfg = replace(ctx.cfg, tasks=tuple(tasks), worlds=ctx.cfg.worlds[:n_worlds])
    return evaluate_chunks(ctx.truss, genes, cfg, [len(genes)], [seed], ctx.tasks)


class _ContextLost(Exception):
    """The scattered context died with the last worker holding it."""


class DaskEvaluator(Evaluator):
    """An Evaluator whose chunks are Dask tasks on `client`'s cluster, one task per chunk."""

    def __init__(
        self, truss: Truss, cfg: EvalConfig, client, chunk_size: int = DEFAULT_CHUNK_SIZE
    ) -> None:
        super().__init__(truss, cfg, chunk_size=chunk_size)
        self.client = client
        self.address = client.scheduler.address
        self._ctx = None
        check_workers(client, truss)
        self._context = _Context(
            truss, truss.hash, cfg, {t: get_task(t) for t in cfg.tasks}, project_version()
        )
        self._ctx = client.scatter(self._context, broadcast=True, hash=False)

    def _run(self, jobs: list[Job]) -> list[list[np.ndarray]]:
        for attempt in range(RESCATTERS + 1):
            try:
                return self._submit(jobs)
            except _ContextLost:  # every worker holding it died: scatter it again
                if attempt == RESCATTERS:
                    raise ClusterError(
                        "the workers holding the run's truss kept dying "
                        f"({attempt + 1} in one evaluation)"
                    ) from None
                self._ctx = self.client.scatter(self._context, broadcast=True, hash=False)
        raise AssertionError("unreachable")

    def _submit(self, jobs: list[Job]) -> list[list[np.ndarray]]:
        from distributed import wait

        futs = []
        try:
            self._connected()
            for genes, cfg, parts, seeds in jobs:
                for (a, b), s in zip(parts, seeds, strict=True):
                    futs.append(
                        self.client.submit(
                            evaluate_chunk,
                            self._ctx,
                            genes[a:b],
                            cfg.tasks,
                            s,
                            len(cfg.worlds),
                            pure=False,
                        )
                    )
            while True:  # wait, noticing a lost scheduler at once (Dask would keep trying)
                try:
                    with self.client.as_current():
                        wait(futs, timeout=POLL_S)
                    break
                except TimeoutError:
                    self._connected()
            flat = iter(self.client.gather(futs))
            return [[next(flat) for _ in parts] for _, _, parts, _ in jobs]
        except BaseException as e:  # Ctrl-C or a failure: the cluster drops this evaluation
            lost = self.client.status != "running" or "connection-lost" in str(e)
            if futs and not lost:
                self.client.cancel(futs)
            if lost and isinstance(e, Exception) and not isinstance(e, WorkerMismatch):
                raise ClusterLost(
                    f"lost the Dask scheduler {self.address} mid-evaluation"
                ) from None
            if not lost and isinstance(e, Exception) and self._ctx.status != "finished":
                raise _ContextLost from None
            raise

    def _connected(self) -> None:
        if self.client.status != "running":
            raise ClusterLost(f"lost the Dask scheduler {self.address} mid-evaluation")

    def close(self) -> None:
        """Release the scattered context (the client stays open: it belongs to the caller)."""
        if self._ctx is not None and self.client.status == "running":
            try:
                self._ctx.release()
            except Exception:
                pass
        self._ctx = None


@contextmanager
def open_evaluator(
    truss: Truss,
    cfg: EvalConfig,
    workers: int = 1,
    scheduler: str | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    echo=None,
) -> Iterator[Evaluator]:
    """The Evaluator of a run: a local process pool of `workers` without `scheduler`, else
    the Dask cluster it names (`parse_scheduler`); `echo` gets the line saying where."""
    if scheduler is None:
        with Evaluator(truss, cfg, workers=workers, chunk_size=chunk_size) as ev:
            yield ev
        return
    where = parse_scheduler(scheduler)
    with Cluster(where) as cl, DaskEvaluator(truss, cfg, cl.client, chunk_size) as ev:
        if echo is not None:
            echo(cl.describe())
        yield ev
