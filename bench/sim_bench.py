"""Simulator throughput: spring updates per second (beams x designs x steps / wall second)."""

from __future__ import annotations

import time

import numpy as np

from sim.engine import Simulator, settled_start
from sim.truss import load_truss

REPEATS = 5


def spring_rate(truss, B: int, dtype: type, steps: int) -> tuple[float, float]:
    """Median spring updates per second and µs per step over REPEATS runs of `steps` steps."""
    rng = np.random.default_rng(0)
    sim = Simulator(truss, rng.integers(0, truss.n_channels, (B, truss.n_beams)), dtype=dtype)
    sim.reset(settled_start(truss))
    sim.set_valves(rng.random((B, truss.n_channels)) < 0.5)
    sim.advance(20)
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        sim.advance(steps)
        times.append(time.perf_counter() - t0)
    t = float(np.median(times))
    return truss.n_beams * B * steps / t, t / steps * 1e6


def run() -> list[dict]:
    table = load_truss("examples/table.json")
    out = []
    for dtype in (np.float64, np.float32):
        for B in (1, 8, 64, 256):
            steps = max(50, 20000 // B)
            rate, us = spring_rate(table, B, dtype, steps)
            out.append({
                "name": f"sim table B={B} {np.dtype(dtype).name}",
                "value": rate / 1e6,
                "unit": "M spring updates/s",
                "detail": f"{us:.1f} µs per 1 ms step, median of {REPEATS} x {steps} steps",
            })  # fmt: skip
    return out
