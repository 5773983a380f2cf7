"""Environment throughput for PPO: env steps per second of one `TrussEnv` and of a batched
`TrussVecEnv` (one control period = 3 s of simulated time per env step on the table), on
both simulator backends in the same run; and the training env of `truss-codesign train`
(the committed design's forward task, 1 s periods, float64, randomised) in simulated
truss-seconds per wall second and per CPU second, for several batch sizes and thread counts."""

from __future__ import annotations

import time

import numpy as np

from bench.backends import backend, plural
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


def _truss_seconds_rate(vec, rng, steps: int) -> tuple[float, float]:
    """Simulated truss-seconds per wall second and per CPU second (this process's, all
    threads) of `steps` env steps of `vec` with random actions, after one warm-up step."""
    n = vec.num_envs
    vec.step(rng.integers(0, 64, n))
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        vec.step(rng.integers(0, 64, n))
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    sim_s = steps * n * vec.core.period
    return sim_s / wall, sim_s / cpu


def training_env_rows(design_dir: str = "examples/table_design", steps: int = 24) -> list[dict]:
    """Truss-seconds per second of `train`'s env (forward, 1 s periods, float64, randomised)
    on the committed design: numpy at N = 32, compiled at N = 32, 64, 128 on 1 and 2 threads."""
    from codesign.design_folder import env_config, load_design

    design = load_design(design_dir)
    task = get_task("forward")
    cfg = env_config(design, task, True, control_period_s=1.0)
    rng = np.random.default_rng(0)
    setups = [("numpy", 1, 32)] + [("compiled", t, n) for t in (1, 2) for n in (32, 64, 128)]
    rows = []
    for name, threads, n in setups:
        with backend(name, threads):
            vec = TrussVecEnv(
                design.truss,
                design.channel_map.channels,
                task,
                n,
                cfg,
                design.channel_map.contraction,
            )
            vec.reset(seed=0)
            wall, cpu = _truss_seconds_rate(vec, rng, steps if name == "compiled" else 4)
        where = f"{name}, {plural(threads, 'thread')}" if name == "compiled" else name
        for value, per in ((wall, "wall"), (cpu, "CPU")):
            rows.append(
                {
                    "name": f"train env N={n} ({where})",
                    "value": value,
                    "unit": f"truss-s / {per} s",
                    "detail": "table_design forward, 1 s periods, float64, randomised",
                }
            )
    return rows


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
    return rows + training_env_rows()
