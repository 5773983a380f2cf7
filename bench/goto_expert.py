"""The goto expert's two choices, measured (`codesign.goto_expert`, docs/policies.md):

    python -m bench.goto_expert [DIR] [--goals N] [--seed S]      (default examples/table_design)

- The vented step between gaits: the forward sequence looped for 8 cycles from the standing
  pose, as the GA plays it and with every valve vented for one step between cycles, in
  `evaluate`'s 50 worlds: the steady walk (cycles 2-8) in m/min, mean and slowest world.
- The gait choice: the expert (planning `LOOKAHEAD` measured gait cycles ahead) against a
  fixed cone (forward while the goal is within 40 to 70 degrees of straight
  ahead, else the turn towards it), over N goto episodes (evaluate's family of worlds, goals
  uniform within 2 m) of seed S, which is neither the held-out seed nor the validation seed:
  success and mean time to reach.

float64 physics, 3 s control periods (the sequences' step), as training plays them.
"""

from __future__ import annotations

import argparse

import numpy as np

from codesign.design_folder import load_design
from codesign.env import EnvConfig
from codesign.goto import goal_episodes, play_goto
from codesign.goto_expert import GotoExpert, goto_gaits
from codesign.heldout import held_out_worlds
from codesign.tasks import get_task
from codesign.worlds import EVALUATION_RANGES, place
from sim.engine import Simulator, Variation, settled_start
from sim.observation import travel

CYCLES = 8
CONES_DEG = (40.0, 50.0, 60.0, 70.0)


class ConeExpert(GotoExpert):
    """The expert with the fixed-cone choice instead of its own (the comparison)."""

    def __init__(self, truss, gaits, cone_deg: float) -> None:
        super().__init__(truss, gaits)
        self.cos_cone = np.cos(np.radians(cone_deg))

    def choose(self, goal_body: np.ndarray) -> np.ndarray:
        g = np.asarray(goal_body, dtype=np.float64)
        ahead = g[:, 0] >= self.cos_cone * np.hypot(g[:, 0], g[:, 1])
        return np.where(ahead, 0, np.where(g[:, 1] >= 0, 1, 2))


def forward_walk(design, vent: bool) -> np.ndarray:
    """m/min (50,) of the looped forward sequence over cycles 2..CYCLES in evaluate's worlds,
    with or without a vented step before every cycle after the first."""
    worlds = held_out_worlds()
    n = len(worlds)
    truss = design.truss
    var = Variation(
        friction=np.array([w.friction for w in worlds]), speed=np.array([w.speed for w in worlds])
    )
    sim = Simulator(
        truss,
        np.repeat(design.channel_map.channels[None], n, 0),
        contraction=design.channel_map.contraction,
        variation=var,
        dtype=np.float64,
    )
    start = np.stack([place(settled_start(truss), w.yaw_deg, w.offset_m) for w in worlds])
    sim.reset(start)
    seq = design.sequence("forward")
    vented = np.zeros((n, truss.n_channels), dtype=bool)
    marks, times, t = [], [], 0.0
    for c in range(CYCLES):
        if vent and c:
            sim.set_valves(vented)
            sim.run(seq.step_seconds)
            t += seq.step_seconds
        if c == 1:
            marks.append(travel(truss, sim.positions, start)[:, 0])
            times.append(t)
        for row in seq.pattern:
            sim.set_valves(np.repeat(row[None], n, 0))
            sim.run(seq.step_seconds)
            t += seq.step_seconds
    marks.append(travel(truss, sim.positions, start)[:, 0])
    times.append(t)
    return (marks[1] - marks[0]) * 60.0 / (times[1] - times[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("design", nargs="?", default="examples/table_design")
    ap.add_argument("--goals", type=int, default=128)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args()
    design = load_design(args.design)
    print(f"goto expert on {args.design}: float64, 3 s control periods")
    for vent in (False, True):
        v = forward_walk(design, vent)
        how = "with a vented step" if vent else "as the GA loops it"
        print(
            f"forward {how}: {v.mean():.3f} m/min mean, {v.min():.3f} slowest, over "
            f"{len(v)} worlds (cycles 2-{CYCLES})"
        )
    task = get_task("goto")
    gaits = goto_gaits(design)
    cfg = EnvConfig(control_period_s=gaits.step_seconds, episode_seconds=task.seconds)
    eps = goal_episodes(args.goals, args.seed, EVALUATION_RANGES)
    experts = [("the expert's choice", GotoExpert(design.truss, gaits))] + [
        (f"cone {cone:g} deg", ConeExpert(design.truss, gaits, cone)) for cone in CONES_DEG
    ]
    for name, expert in experts:
        res = play_goto(design, task, cfg, eps, expert)
        ok = res.success
        print(
            f"{name}: success {ok.mean():.1%} of {len(eps)} goals (seed {args.seed}), "
            f"mean time {res.time_s[ok].mean():.0f} s, falls {int(res.fallen.sum())}"
        )


if __name__ == "__main__":
    main()
