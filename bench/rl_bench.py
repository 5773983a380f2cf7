"""Environment throughput for PPO: env steps per second of one `TrussEnv` and of a batched
`TrussVecEnv` (one control period = 3 s of simulated time per env step on the table), on
both simulator backends in the same run."""

from __future__ import annotations

import time

import numpy as np

from bench.backends import backend
from codesign.env import EnvConfig, TrussEnv, TrussVecEnv
from codesign.tasks import get_task
from sim.truss import load_truss

REPEATS = 3
STEPS = 2


def _channels(truss) -> np.ndarray:
    """A fixed channel map (beam index mod C): throughput does not depend on buildability."""
    return np.where(truss.passive, -1, np.arange(truss.n_beams) % truss.n_channels)


def _rate(step, num_envs: int) -> float:
    """Median env steps per second over REPEATS runs of STEPS steps."""
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for _ in range(STEPS):
            step()
        times.append(time.perf_counter() - t0)
    return num_envs * STEPS / float(np.median(times))


def run() -> list[dict]:
    """Env steps per second, single and vectorised, on the table's forward task, on both
    backends (the compiled one on every core's thread)."""
    truss = load_truss("examples/table.json")
    task = get_task("forward")
    rng = np.random.default_rng(0)
    rows = []
    rates: dict[tuple, float] = {}
    for name in ("numpy", "compiled"):
        with backend(name):
            for dtype in ("float64", "float32"):
                cfg = EnvConfig(dtype=dtype, randomize=True)
                env = TrussEnv(truss, _channels(truss), task, cfg)
                env.reset(seed=0)
                rate = _rate(lambda env=env: env.step(int(rng.integers(64))), 1)
                rates[(name, "single", dtype)] = rate
                rows.append(
                    {
                        "name": f"env steps/s, single TrussEnv ({dtype}, {name})",
                        "value": rate,
                        "unit": "steps/s",
                        "detail": f"table, "
                        f"{cfg.control_period_s or 3.0:g} s per step, median of "
                        f"{REPEATS}x{STEPS}",
                    }
                )
            for n in (8, 32):
                vec = TrussVecEnv(
                    truss, _channels(truss), task, n, EnvConfig(dtype="float32", randomize=True)
                )
                vec.reset(seed=0)
                rate = _rate(lambda vec=vec, n=n: vec.step(rng.integers(0, 64, n)), n)
                rates[(name, n, "float32")] = rate
                rows.append(
                    {
                        "name": f"env steps/s, TrussVecEnv N={n} (float32, {name})",
                        "value": rate,
                        "unit": "steps/s",
                        "detail": "one batched simulator call per period",
                    }
                )
    for key in (("single", "float64"), ("single", "float32"), (32, "float32")):
        what = "single TrussEnv" if key[0] == "single" else f"TrussVecEnv N={key[0]}"
        rows.append(
            {
                "name": f"env steps/s compiled / numpy, {what} ({key[1]})",
                "value": rates[("compiled", *key)] / rates[("numpy", *key)],
                "unit": "x",
                "detail": "same run",
            }
        )
    rows.append(
        {
            "name": "vectorised speed-up (N=32 vs single, float32, compiled)",
            "value": rates[("compiled", 32, "float32")] / rates[("compiled", "single", "float32")],
            "unit": "x",
            "detail": "same run",
        }
    )
    return rows
