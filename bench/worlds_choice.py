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
from codesign.worlds import EVAL_WORLDS, draw_worlds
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
    n, counts = passed_held(run, ks)
    print(f"{run}: {n} front members, worlds: nominal + {max(ks)} own + {EVAL_WORLDS} held out")
    print(f"{'task':10s} " + "  ".join(f"K={k}: passed/held" for k in ks))
    for t, cells in counts.items():
        row = "  ".join(f"{f'{p:>9d}/{h:<4d}':>18s}" for p, h in cells)
        print(f"{t:10s} {row}", flush=True)


def passed_held(run: Path, ks: list[int]) -> tuple[int, dict[str, list[tuple[int, int]]]]:
    """(front members, {task: [(passed, held) for each K in ks]}) of the start in `run`."""
    truss = load_truss(run / "truss.json")
    pareto = read_json(run / "pareto.json")
    seed = read_json(run / "checkpoint.json")["seed"]
    members = pareto["members"]
    own = draw_worlds(seed, max(ks))  # nominal first
    worlds = (*own, *held_out_worlds())
    W, n = len(worlds), len(members)
    maps = [channel_map(truss, np.array(m["channels"]), m.get("contraction")) for m in members]
    chans = np.stack([c.channels for c in maps])
    con = None if maps[0].contraction is None else np.stack([c.contraction for c in maps])
    counts = {}
    for t in pareto["tasks"]:
        task = get_task(t)
        pats = np.stack([np.array(m["sequences"][t], dtype=bool) for m in members])
        traj = simulate_task(
            truss,
            chans,
            pats,
            task.seconds,
            con,
            dtype=np.float64,
            record_every_s=RECORD_EVERY_S,
            worlds=worlds,
        )
        # at every stop of the task (the last frame alone unless it stops): (stops, members, W)
        ms = task.measure_at(truss, traj, [int(f) for f in stop_frames(task, traj)])
        obj = np.stack(
            [np.where(m["fallen"], -task.fall_penalty, m["score"]).reshape(n, W) for m in ms]
        )
        met = np.stack([task.met(m).reshape(n, W)[:, len(own) :] for m in ms])
        floor = task.floor_for(truss)
        counts[t] = []
        for k in ks:
            worst = obj[:, :, : k + 1].min(axis=2)  # (stops, members)
            stop = worst.argmax(axis=0)  # each member's stop, as the search would save it
            rows = np.arange(n)
            passed = worst[stop, rows] >= floor
            holds = met[stop, rows].mean(axis=1) >= SHARE
            counts[t].append((int(passed.sum()), int((passed & holds).sum())))
    return n, counts


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
