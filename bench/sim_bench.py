"""Simulator throughput on the table, both backends in the same run: spring updates per
second (beams x designs x steps / wall second), the compiled kernel on one and on two
threads, its vectorised blocks of designs against one design at a time (`sim.kernel`), and
its start-up (first compile, then a second process loading numba's cache)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sim import compiled
from sim.engine import Simulator, settled_start
from sim.truss import load_truss

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 5
SIZES = (1, 8, 64, 256)


def spring_rate(
    truss, B: int, dtype: type, steps: int, backend: str, block: int | None = None
) -> tuple[float, float]:
    """Median spring updates per second and µs per step over REPEATS runs of `steps` steps
    (`block`: the compiled kernel's designs per block, serially; None = its default)."""
    rng = np.random.default_rng(0)
    ch = rng.integers(0, truss.n_channels, (B, truss.n_beams))
    sim = Simulator(truss, ch, dtype=dtype, backend=backend)
    sim.reset(settled_start(truss))
    sim.set_valves(rng.random((B, truss.n_channels)) < 0.5)
    sim.advance(20)
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        if block is None:
            sim.advance(steps)
        else:
            sim._compiled_advance(steps, parallel=False, block=block)
        times.append(time.perf_counter() - t0)
    t = float(np.median(times))
    return truss.n_beams * B * steps / t, t / steps * 1e6


_FIRST_STEP = """
import time, numpy as np
t0 = time.perf_counter()
from sim.engine import Simulator
from sim.truss import load_truss
t = load_truss("examples/table.json")
s = Simulator(t, np.zeros((1, t.n_beams), int), dtype=np.float32)
s.advance(1)
print(time.perf_counter() - t0)
"""


def start_up() -> list[dict]:
    """Seconds from a new process's first import to its first table step, with an empty
    numba cache (compiles) and then with the cache that run left (loads)."""
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("first compile", "second process"):
            t0 = time.perf_counter()
            out = subprocess.run(
                [sys.executable, "-c", _FIRST_STEP],
                cwd=ROOT,
                env=env,
                capture_output=True,
                text=True,
                check=True,
            )
            wall = time.perf_counter() - t0
            rows.append(
                {
                    "name": f"compiled start-up, {label}",
                    "value": float(out.stdout.strip()),
                    "unit": "s to the first step",
                    "detail": f"import + load + one float32 step; {wall:.2f} s with the interpreter",
                }
            )
    return rows


def run() -> list[dict]:
    table = load_truss("examples/table.json")
    out = []
    if not compiled.available():
        raise RuntimeError("numba is not installed: the compiled backend cannot be measured")
    cores = os.cpu_count() or 1
    rates: dict[tuple, float] = {}
    for dtype in (np.float64, np.float32):
        name = np.dtype(dtype).name
        for B in SIZES:
            steps = max(50, 20000 // B)
            for backend, threads in (("numpy", 1), ("compiled", 1), ("compiled", cores)):
                if backend == "compiled" and threads > 1 and B == 1:
                    continue  # one design runs on one thread
                compiled.set_threads(threads)
                n = steps if backend == "numpy" else 4 * steps
                rate, us = spring_rate(table, B, dtype, n, backend)
                rates[(name, B, backend, threads)] = rate
                label = backend if backend == "numpy" else f"compiled, {threads} thread"
                label += "s" if threads > 1 else ""
                out.append(
                    {
                        "name": f"sim table B={B} {name} {label}",
                        "value": rate / 1e6,
                        "unit": "M spring updates/s",
                        "detail": f"{us:.1f} µs per step, median of {REPEATS} x {n} steps",
                    }
                )
    compiled.set_threads(cores)
    for name in ("float64", "float32"):
        for B in SIZES:
            out.append(
                {
                    "name": f"compiled / numpy, table B={B} {name}, 1 thread",
                    "value": rates[(name, B, "compiled", 1)] / rates[(name, B, "numpy", 1)],
                    "unit": "x",
                    "detail": "same run",
                }
            )
    if cores > 1:
        for B in SIZES[1:]:
            out.append(
                {
                    "name": f"compiled {cores} threads / 1 thread, table B={B} float64",
                    "value": rates[("float64", B, "compiled", cores)]
                    / rates[("float64", B, "compiled", 1)],
                    "unit": "x",
                    "detail": "same run",
                }
            )
    compiled.set_threads(1)
    for name, dtype in (("float64", np.float64), ("float32", np.float32)):
        for B in SIZES[2:]:
            steps = 4 * max(50, 20000 // B)
            one = spring_rate(table, B, dtype, steps, "compiled", block=1)[0]
            out.append(
                {
                    "name": f"compiled blocks / one design at a time, table B={B} {name}",
                    "value": rates[(name, B, "compiled", 1)] / one,
                    "unit": "x",
                    "detail": f"same run, 1 thread; one at a time {one / 1e6:.1f} M spring updates/s",
                }
            )
    compiled.set_threads(cores)
    out.append(
        {
            "name": "compiled float32 / float64, table B=64, 1 thread",
            "value": rates[("float32", 64, "compiled", 1)] / rates[("float64", 64, "compiled", 1)],
            "unit": "x",
            "detail": "same run",
        }
    )
    return out + start_up()


if __name__ == "__main__":
    for row in run():
        print(row)
