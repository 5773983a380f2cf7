"""Evaluation on a Dask cluster: the same objectives and the same evolve run as the local pool
on the small truss, a killed worker or a lost scheduler does not change the result, Ctrl-C
cancels the cluster's work, and wrong workers and wrong addresses are refused in one line."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

distributed = pytest.importorskip("distributed")

from codesign import cluster as cluster_mod  # noqa: E402
from codesign.cli import cli  # noqa: E402
from codesign.cluster import (  # noqa: E402
    ClusterLost,
    DaskEvaluator,
    WorkerMismatch,
    parse_scheduler,
)
from codesign.ga import GA  # noqa: E402
from codesign.gene import Gene, GeneSpec, random_gene  # noqa: E402
from codesign.half_graph import half_graph  # noqa: E402
from codesign.rollouts import EvalConfig, Evaluator  # noqa: E402
from codesign.tasks import TASKS, get_task, register_task, tilt_task, turn_task  # noqa: E402
from sim.truss import load_truss  # noqa: E402

SMALL_PATH = "examples/small.json"
SMALL = load_truss(SMALL_PATH)
TASK_NAMES = ("_cl_forward", "_cl_turn", "_cl_tilt")
BIN = Path(sys.executable).parent
OUTPUTS = ("history.jsonl", "pareto.json", "channels.json", "sequences.json")

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module", autouse=True)
def short_tasks():
    """Short tasks registered in this process only: the workers get their definitions from
    the run (scattered), as they would a user's own tasks."""
    fwd = get_task("forward")
    register_task(type(fwd)(**{**fwd.__dict__, "name": "_cl_forward", "seconds": 3.0}))
    register_task(turn_task(90.0, name="_cl_turn", seconds=3.0))
    register_task(tilt_task(20.0, name="_cl_tilt", seconds=3.0))
    register_task(type(fwd)(**{**fwd.__dict__, "name": "_cl_long", "seconds": 30.0}))
    yield
    for n in (*TASK_NAMES, "_cl_long"):
        TASKS.pop(n, None)


@pytest.fixture(scope="module")
def local_cluster():
    """A LocalCluster of 2 single-threaded worker processes on loopback, closed afterwards."""
    with (
        distributed.LocalCluster(
            n_workers=2,
            processes=True,
            threads_per_worker=1,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=50,
        ) as lc,
        distributed.Client(lc, set_as_default=False) as client,
    ):
        yield lc, client


def _run_evolve(out: Path, *extra: str, gens: int = 6):
    """One evolve run of the small truss through the CLI; returns click's Result."""
    args = [
        "evolve",
        SMALL_PATH,
        "--tasks",
        ",".join(TASK_NAMES),
        "--population",
        "6",
        "--generations",
        str(gens),
        "--loop",
        "2",
        "--steps",
        "2",
        "--refine",
        "1",
        "--refine-candidates",
        "1",
        "--specialists",
        "1",
        "--starts",
        "apart",  # one start: the cluster is under test, not the starts
        "--max-minutes",
        "0",
        "--no-rrd",
        "--out",
        str(out),
        *extra,
    ]
    return CliRunner().invoke(cli, args)


def _outputs(out: Path) -> dict[str, object]:
    res = {f: (out / f).read_text() for f in OUTPUTS}
    res["pareto.json"] = json.loads(res["pareto.json"])
    return res


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """The local pool's run (one worker, in this process) that every executor must repeat."""
    out = tmp_path_factory.mktemp("reference") / "run"
    r = _run_evolve(out, "--workers", "1")
    assert r.exit_code == 0, r.output
    return _outputs(out)


def _genes(n: int, tasks: tuple[str, ...] = TASK_NAMES) -> list:
    spec = GeneSpec(tasks=tasks, n_steps=2)
    rng = np.random.default_rng(7)
    return [random_gene(half_graph(SMALL), spec, rng) for _ in range(n)]


def test_objectives_depend_on_the_chunk_size_not_on_the_executor(local_cluster) -> None:
    """With physics variation on, every chunk draws its own frictions and masses: the same
    seed gives the same objectives in this process, on 2 or 3 pool workers and on the
    cluster, and another chunk size gives others."""
    _, client = local_cluster
    genes, cfg = _genes(10), EvalConfig(TASK_NAMES, variation=0.2)
    seed = np.random.SeedSequence(3, spawn_key=(1, 4))
    with Evaluator(SMALL, cfg, chunk_size=3) as ev:
        here = ev(genes, seed)
        assert np.array_equal(ev(genes, seed), here)  # the seed object is not used up
    for workers in (2, 3):
        with Evaluator(SMALL, cfg, workers=workers, chunk_size=3) as ev:
            assert np.array_equal(ev(genes, seed), here), workers
    scatters = []
    real = client.scatter
    client.scatter = lambda data, **kw: scatters.append(kw) or real(data, **kw)
    try:
        with DaskEvaluator(SMALL, cfg, client, chunk_size=3) as ev:
            assert np.array_equal(ev(genes, seed), here)
            turn = [Gene(g.half, g.sequences[1:2], g.contraction) for g in genes[:6]]
            assert np.array_equal(ev(turn, seed, TASK_NAMES[1:2]), here[:6, 1:2])
    finally:
        del client.scatter
    assert len(scatters) == 1 and scatters[0]["broadcast"]  # once per run, to every worker
    with Evaluator(SMALL, cfg, chunk_size=5) as ev:
        assert not np.array_equal(ev(genes, seed), here)


@pytest.mark.slow
def test_evolve_on_a_cluster_repeats_the_local_pool(tmp_path: Path, reference, local_cluster):
    lc, _ = local_cluster
    r = _run_evolve(tmp_path / "pool2", "--workers", "2")
    assert r.exit_code == 0, r.output
    assert _outputs(tmp_path / "pool2") == reference
    r = _run_evolve(tmp_path / "dask", "--scheduler", lc.scheduler_address)
    assert r.exit_code == 0, r.output
    assert f"evaluating on the Dask scheduler {lc.scheduler_address} (2 workers)" in r.output
    assert _outputs(tmp_path / "dask") == reference


@pytest.mark.slow
def test_random_search_on_local_n_repeats_the_local_pool(tmp_path: Path) -> None:
    pool, dask = tmp_path / "pool", tmp_path / "dask"
    r = _run_evolve(pool, "--random-search", "--workers", "1", gens=2)
    assert r.exit_code == 0, r.output
    r = _run_evolve(dask, "--random-search", "--scheduler", "local:2", gens=2)
    assert r.exit_code == 0, r.output
    assert "evaluating on the local Dask cluster tcp://127.0.0.1:" in r.output
    assert _outputs(dask) == _outputs(pool)


def _when_busy(scheduler, action, timeout: float = 30.0) -> threading.Thread:
    """Run action(worker address) in a thread as soon as a worker is processing a chunk."""

    def watch() -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:  # the scheduler's own thread changes these as we read them
                busy = [ws.address for ws in list(scheduler.workers.values()) if ws.processing]
            except RuntimeError:  # "changed size during iteration": look again
                continue
            if busy:
                action(busy[0])
                return
            time.sleep(0.002)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


def _on_call(monkeypatch, n: int, hook) -> None:
    """Call hook() when the GA's n-th generation starts its first evaluation (a posture
    specialist's generation may evaluate more than once: its held-state screen first)."""
    state = {"generation": 0, "fired": False}
    real_step, real_evaluate = GA.step, GA._evaluate

    def step(self):
        state["generation"] += 1
        return real_step(self)

    def evaluate(self, genes, only=None):
        if state["generation"] == n and not state["fired"]:
            state["fired"] = True
            hook()
        return real_evaluate(self, genes, only)

    monkeypatch.setattr(GA, "step", step)
    monkeypatch.setattr(GA, "_evaluate", evaluate)


@pytest.mark.slow
def test_a_killed_worker_costs_its_chunks_a_retry_not_the_run(
    tmp_path: Path, reference, local_cluster, monkeypatch
) -> None:
    lc, client = local_cluster
    client.wait_for_workers(2, timeout=60)
    pids = client.run(os.getpid)
    killed: list[tuple[str, int]] = []

    def kill(addr: str) -> None:
        os.kill(pids[addr], signal.SIGKILL)
        killed.append((addr, pids[addr]))

    watcher: list[threading.Thread] = []
    _on_call(monkeypatch, 4, lambda: watcher.append(_when_busy(lc.scheduler, kill)))
    r = _run_evolve(tmp_path / "dask", "--scheduler", lc.scheduler_address)
    assert r.exit_code == 0, r.output
    watcher[0].join(5)
    assert killed, "no worker was busy to kill"
    addr, pid = killed[0]
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # that worker process is gone; the nanny started another
    assert _outputs(tmp_path / "dask") == reference


@pytest.mark.slow
def test_the_last_worker_holding_the_run_dying_costs_a_rescatter() -> None:
    genes, cfg = _genes(40, ("_cl_long",)), EvalConfig(("_cl_long",))
    seed = np.random.SeedSequence(2)
    with Evaluator(SMALL, cfg, chunk_size=1) as ev:
        want = ev(genes, seed)
    with (
        distributed.LocalCluster(
            n_workers=1,
            processes=True,
            threads_per_worker=1,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=50,
        ) as lc,
        distributed.Client(lc, set_as_default=False) as client,
    ):
        (pid,) = client.run(os.getpid).values()
        with DaskEvaluator(SMALL, cfg, client, chunk_size=1) as ev:
            ev(genes[:1], seed)  # compiled and settled
            t = _when_busy(lc.scheduler, lambda addr: os.kill(pid, signal.SIGKILL))
            got = ev(genes, seed)
            t.join(5)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert np.array_equal(got, want)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=30)


@pytest.mark.slow
def test_a_lost_scheduler_stops_cleanly_and_resume_completes_without_it(
    tmp_path: Path, reference, monkeypatch
) -> None:
    """`dask scheduler` and `dask worker` as a user starts them; the scheduler is killed in
    the fifth generation (the second of all tasks): the run stops with the fourth's
    checkpoint and pick, --resume without the cluster finishes it, and the result is the
    uninterrupted local run's."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    sched = subprocess.Popen(
        [
            str(BIN / "dask"),
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--no-dashboard",
        ],
        **quiet,
    )
    worker = None
    try:
        worker = subprocess.Popen(
            [
                str(BIN / "dask"),
                "worker",
                address,
                "--nworkers",
                "2",
                "--nthreads",
                "1",
                "--no-dashboard",
                "--host",
                "127.0.0.1",
                "--death-timeout",
                "30",
            ],
            **quiet,
        )
        _on_call(monkeypatch, 5, lambda: _stop(sched))
        out = tmp_path / "run"
        r = _run_evolve(out, "--scheduler", address)
        assert r.exit_code == 1, r.output
        assert isinstance(r.exception, ClusterLost), r.exception
        assert f"lost the Dask scheduler {address}" in str(r.exception)
        assert "the checkpoint of generation 4" in str(r.exception)
        assert "stopped by the lost Dask scheduler after generation 4" in r.output
        assert json.loads((out / "checkpoint.json").read_text())["generation"] == 4
        assert len((out / "history.jsonl").read_text().splitlines()) == 4
        assert json.loads((out / "pareto.json").read_text())["generations"] == 4
    finally:
        _stop(sched)
        if worker is not None:
            _stop(worker)
    monkeypatch.undo()
    r = _run_evolve(out, "--resume", "--workers", "1")
    assert r.exit_code == 0, r.output
    assert "resuming at generation 4" in r.output
    assert _outputs(out) == reference


@pytest.fixture
def default_sigint():
    """SIGINT raising KeyboardInterrupt, as under a terminal: a suite started in the
    background by a non-interactive shell (`make test &`) inherits SIGINT ignored."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_ctrl_c_cancels_the_clusters_futures(local_cluster, default_sigint) -> None:
    lc, client = local_cluster
    client.wait_for_workers(2, timeout=60)
    genes, cfg = _genes(200, ("_cl_long",)), EvalConfig(("_cl_long",))
    with DaskEvaluator(SMALL, cfg, client, chunk_size=1) as ev:
        ev(genes[:2], np.random.SeedSequence(0))  # workers have compiled and settled
        before = set(lc.scheduler.tasks)  # the scattered context
        stopped, lock = threading.Event(), threading.Lock()

        def press() -> None:
            # Ctrl-C 0.3 s into the evaluation (its 200 chunks take several seconds), pressed
            # again while unanswered: CPython drops a KeyboardInterrupt raised inside a weakref
            # callback ("Exception ignored in ..."), and a user presses again.
            stopped.wait(0.3)
            while not stopped.is_set():
                with lock:
                    if not stopped.is_set():
                        os.kill(os.getpid(), signal.SIGINT)
                stopped.wait(1.0)

        t = threading.Thread(target=press, daemon=True)
        finished = []
        t.start()
        with pytest.raises(KeyboardInterrupt):
            try:
                ev(genes, np.random.SeedSequence(1))
                finished.append(True)
                time.sleep(5)  # a late signal lands here
            finally:
                with lock:
                    stopped.set()
        assert not finished, "the evaluation ended before Ctrl-C"
        t.join(5)
        end = time.monotonic() + 10
        while set(lc.scheduler.tasks) - before and time.monotonic() < end:
            time.sleep(0.05)
        # The futures are still referenced by the traceback: only cancelling freed them.
        assert set(lc.scheduler.tasks) - before == set()


def test_workers_with_another_version_or_truss_hash_are_refused(local_cluster, monkeypatch):
    lc, client = local_cluster
    client.wait_for_workers(2, timeout=60)
    workers = sorted(client.scheduler_info(n_workers=-1)["workers"])
    other = load_truss(SMALL_PATH)
    other.__dict__["hash"] = "0" * 16  # as if this process's truss code hashed it otherwise
    with pytest.raises(WorkerMismatch, match=f"refusing worker {workers[0]} hashes the truss"):
        DaskEvaluator(other, EvalConfig(TASK_NAMES), client)
    monkeypatch.setattr(cluster_mod, "project_version", lambda: "0.0.0")
    with pytest.raises(WorkerMismatch) as e:
        DaskEvaluator(SMALL, EvalConfig(TASK_NAMES), client)
    for w in workers:
        assert f"{w} runs truss-toolkit" in str(e.value) and "this run 0.0.0" in str(e.value)


def test_parse_scheduler() -> None:
    assert parse_scheduler("local:3").local_workers == 3
    assert parse_scheduler("tcp://10.0.0.5:8786").address == "tcp://10.0.0.5:8786"
    for bad in ("local:0", "local:x", "10.0.0.5:8786", "tcp://host", "http://h:1", "tcp://:1"):
        with pytest.raises(ValueError, match="expected tcp://HOST:PORT"):
            parse_scheduler(bad)


@pytest.mark.parametrize(
    "scheduler, message",
    [
        ("local:zero", "error: --scheduler 'local:zero': expected tcp://HOST:PORT"),
        ("unreachable", "no Dask scheduler answers there"),
    ],
)
def test_scheduler_errors_are_one_line(tmp_path: Path, scheduler: str, message: str) -> None:
    if scheduler == "unreachable":
        scheduler = f"tcp://127.0.0.1:{_free_port()}"
    env = {**os.environ, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s"}
    r = subprocess.run(
        [
            str(BIN / "truss-codesign"),
            "evolve",
            SMALL_PATH,
            "--scheduler",
            scheduler,
            "--out",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=90,
    )
    assert r.returncode == 1, r.stderr
    assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
    assert message in r.stderr
