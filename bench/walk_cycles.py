"""Does a design's forward gait walk, or lunge once and stand? Its forward sequence looped
from the standing pose in the nominal world, and the body centre's travel along the front
at every cycle end:

    python -m bench.walk_cycles DIR [DIR...] [--seconds S]      (default 96 s)

float64 physics at the sequence's step, as `train` plays it. A walk advances about as far in
every cycle; a lunge advances in the first and then creeps. A mirror-symmetric walk keeps
its heading only while its symmetry lasts: open loop, its yaw is an unstable balance (the
committed forward gait walks straight for 36 s, then swings up to 26 degrees either way by
144 s and advances 0.11-0.20 m per cycle instead of 0.30), which a closed loop corrects.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from codesign.design_folder import env_config, load_design, open_loop_actions
from codesign.env import TrussBatch
from codesign.tasks import get_task
from sim.motion import travel_m


def cycle_travel(folder: str, seconds: float) -> tuple[float, list[tuple[float, float]]]:
    """The cycle (s) and (time, forward m) at every cycle end of the looped forward sequence."""
    design = load_design(folder)
    task = get_task("forward")
    seq = replace(design.sequence("forward"), seconds=seconds)  # looped for all `seconds`
    cfg = env_config(design, task, False, episode_seconds=seconds)
    core = TrussBatch(
        design.truss, design.channel_map.channels, task, cfg, 1, design.channel_map.contraction
    )
    core.reset([np.random.default_rng(0)])
    acts = open_loop_actions(seq, core.n_steps, core.period)
    done = False
    while not done:
        _, _, done = core.step(np.full(1, acts[core.t]))
    traj = core.trajectory()
    pos, times = np.asarray(traj.positions, dtype=np.float64), np.asarray(traj.times)
    cycle = seq.step_seconds * len(seq.pattern)
    rows = []
    for c in range(1, int(seconds // cycle + 1e-9) + 1):
        k = int(np.argmin(np.abs(times - c * cycle)))
        rows.append((float(times[k]), float(travel_m(design.truss, pos[0], pos[k])[0][0])))
    return cycle, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--seconds", type=float, default=96.0)
    a = ap.parse_args()
    for folder in a.folders:
        cycle, rows = cycle_travel(folder, a.seconds)
        print(f"{folder}: {cycle:g} s cycles")
        prev = 0.0
        for t, x in rows:
            print(f"  {t:6.1f} s  {x:+.3f} m  (this cycle {x - prev:+.3f} m)")
            prev = x


if __name__ == "__main__":
    main()
