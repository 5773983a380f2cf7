"""How many perturbed worlds the search needs: does a design's worst over K worlds predict
how it does in worlds it never saw?

    python -m bench.worlds_choice RUN_DIR [K...]

Takes the final front of an `evolve` run (pareto.json; of each start, in the start1, start2 ...
folders of a run with several starts), plays every member's sequences in
the nominal world, in the first max(K) worlds of the run's own stream
(`worlds.draw_worlds`) and in the 50 held-out worlds of `evaluate` (`codesign.heldout`), in
one simulator call per task. For each K (default 0 1 2 4 8) and task it counts the members
whose worst over the nominal world and the first K worlds reaches the task's floor (for a
task that stops, at the stop that worst is best at, as the search saves it)
("passed") and how many of those meet the task's goal in >= 90 % of the held-out worlds
("held"). A K whose passed members hold is enough; a smaller K that passes members that do
not hold lets the search fit the nominal world.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from codesign.heldout import held_out_worlds
from codesign.rollouts import RECORD_EVERY_S, simulate_task, stop_frames
from codesign.tasks import get_task
from codesign.worlds import draw_worlds
from export.design_files import channel_map
from sim.jsonio import read_json
from sim.truss import load_truss

SHARE = 0.9


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    run = Path(argv[0])
    ks = [int(k) for k in argv[1:]] or [0, 1, 2, 4, 8]
    starts = [p for p in run.glob("start*") if p.is_dir() and p.name[5:].isdigit()]
    starts.sort(key=lambda p: int(p.name[5:]))
    for folder in starts or [run]:
        show_front(folder, ks)
    return 0


def show_front(run: Path, ks: list[int]) -> None:
    """The passed/held table of one start's final front (module docstring)."""
    truss = load_truss(run / "truss.json")
    pareto = read_json(run / "pareto.json")
    seed = read_json(run / "checkpoint.json")["seed"]
    members = pareto["members"]
    own = draw_worlds(seed, max(ks))  # nominal first
    held = held_out_worlds()
    worlds = (*own, *held)
    W = len(worlds)
    chans = np.stack([channel_map(truss, np.array(m["channels"])).channels for m in members])
    print(
        f"{run}: {len(members)} front members, worlds: nominal + {max(ks)} own + "
        f"{len(held)} held out"
    )
    print(f"{'task':10s} " + "  ".join(f"K={k}: passed/held" for k in ks))
    for t in pareto["tasks"]:
        task = get_task(t)
        pats = np.stack([np.array(m["sequences"][t], dtype=bool) for m in members])
        traj = simulate_task(
            truss,
            chans,
            pats,
            task.seconds,
            dtype=np.float64,
            record_every_s=RECORD_EVERY_S,
            worlds=worlds,
        )
        # at every stop of the task (the last frame alone unless it stops): (stops, members, W)
        ms = task.measure_at(truss, traj, [int(f) for f in stop_frames(task, traj)])
        n = len(members)
        obj = np.stack(
            [np.where(m["fallen"], -task.fall_penalty, m["score"]).reshape(n, W) for m in ms]
        )
        met = np.stack([task.met(m).reshape(n, W)[:, len(own) :] for m in ms])
        floor = task.floor_for(truss)
        cells = []
        for k in ks:
            worst = obj[:, :, : k + 1].min(axis=2)  # (stops, members)
            stop = worst.argmax(axis=0)  # each member's stop, as the search would save it
            rows = np.arange(n)
            passed = worst[stop, rows] >= floor
            holds = met[stop, rows].mean(axis=1) >= SHARE
            cells.append(f"{int(passed.sum()):>9d}/{int((passed & holds).sum()):<4d}")
        print(f"{t:10s} " + "  ".join(f"{c:>18s}" for c in cells), flush=True)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
