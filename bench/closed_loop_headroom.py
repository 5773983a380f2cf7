"""How much a closed loop could gain over a design's gait sequences: two hand-written probes.

    python -m bench.closed_loop_headroom [DIR]          (default examples/table_design)

Both play on `evaluate`'s 50 perturbed worlds (same seed, random yaw and offset, friction
+-30 %, actuator speed +-20 %), float32, at 1 s control periods, and print the task
objective as mean +- std. They are not policies: they read what a policy could react to
(the observation's heading; the world's speed, through the timing that suits it) and show
whether reacting pays at all.

- turn_left: the sequence, but once the heading passes `STOP_DEG` hold one valve state for
  the rest of the episode (each of the first 16 states).
- forward: the sequence with each row held 2, 3 (the sequence itself) or 4 s, and the best of
  the three per world (an oracle that knows the world), with the correlation of the
  sequence's distance with the world's friction and actuator speed.
"""

from __future__ import annotations

import sys

import numpy as np

from codesign.design_folder import Design, env_config, load_design
from codesign.env import TrussBatch
from codesign.tasks import get_task
from codesign.worlds import EVAL_SEED, EVAL_WORLDS, EVALUATION_RANGES
from sim.observation import encode_valves, observation_layout

STOP_DEG = 88.0
PERIOD_S = 1.0


def _worlds(design: Design, task_name: str) -> TrussBatch:
    task = get_task(task_name)
    cfg = env_config(design, task, True, ranges=EVALUATION_RANGES, control_period_s=PERIOD_S)
    core = TrussBatch(
        design.truss,
        design.channel_map.channels,
        task,
        cfg,
        EVAL_WORLDS,
        design.channel_map.contraction,
    )
    seeds = np.random.SeedSequence(EVAL_SEED).spawn(EVAL_WORLDS)
    core.reset([np.random.default_rng(s) for s in seeds])
    return core


def _row_actions(design: Design, task: str, n_steps: int, periods_per_row: int) -> np.ndarray:
    pattern = design.sequence(task).pattern
    return encode_valves(pattern[(np.arange(n_steps) // periods_per_row) % len(pattern)])


def turn_stop(design: Design, hold: int | None) -> np.ndarray:
    """turn_left objectives (50,) of the sequence that holds state `hold` past STOP_DEG."""
    core = _worlds(design, "turn_left")
    per_row = round(design.sequence("turn_left").step_seconds / PERIOD_S)
    acts = _row_actions(design, "turn_left", core.n_steps, per_row)
    (heading,) = [f for f in observation_layout(design.truss)["fields"] if f["name"] == "heading"]
    h = int(heading["offset"])
    stopped = np.zeros(core.num, dtype=bool)
    obs, done = core.observe(), False
    while not done:
        if hold is not None:
            stopped |= np.degrees(np.arctan2(obs[:, h + 1], obs[:, h])) >= STOP_DEG
        obs, _, done = core.step(np.where(stopped, hold or 0, acts[core.t]))
    return get_task("turn_left").objective(design.truss, core.trajectory())


def forward_timing(design: Design, periods_per_row: int) -> tuple[np.ndarray, TrussBatch]:
    """forward objectives (50,) with each sequence row held that many periods, and the core."""
    core = _worlds(design, "forward")
    acts = _row_actions(design, "forward", core.n_steps, periods_per_row)
    done = False
    while not done:
        _, _, done = core.step(np.full(core.num, acts[core.t]))
    return get_task("forward").objective(design.truss, core.trajectory()), core


def _cell(x: np.ndarray) -> str:
    return f"{x.mean():.4g} +- {x.std():.3g}"


def main(argv: list[str]) -> int:
    design = load_design(argv[0] if argv else "examples/table_design")
    print(f"turn_left (deg), stop at {STOP_DEG:g} deg and hold a state:")
    print(f"  the sequence       {_cell(turn_stop(design, None))}")
    for hold in range(16):
        print(f"  hold state {hold:2d}      {_cell(turn_stop(design, hold))}")
    print("forward (m), each row held k s:")
    runs = {}
    for k in (2, 3, 4):
        runs[k], core = forward_timing(design, k)
        print(f"  k = {k}              {_cell(runs[k])}")
    best = np.max(np.stack(list(runs.values())), axis=0)
    print(f"  best k per world   {_cell(best)}")
    friction = np.array([d.friction for d in core.draws])
    speed = np.array([d.speed for d in core.draws])
    print(
        f"  correlation of the sequence's distance with friction "
        f"{np.corrcoef(friction, runs[3])[0, 1]:.2f}, actuator speed "
        f"{np.corrcoef(speed, runs[3])[0, 1]:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
