"""The search's chosen design against the best of a random search at as many rollouts.

    python -m bench.ga_vs_random GA_DIR RANDOM_DIR

GA_DIR is an `evolve` run; RANDOM_DIR an `evolve --random-search` run of the same truss, tasks
and seed (the same worlds, the whole budget on random designs) with --budget times the GA run's
starts (a random search has one start). For each task it
prints the chosen design's objective (as the search evaluated it: the worst over the run's
worlds, the same evaluator as the random designs), the best objective any random design
reached on that task (each task's best may be a different design), and whether the chosen
design beats it, by more than the task's resolution (1 cm, 1 degree) or within it. The random
run is read at its first generation with at least as many task rollouts as the whole search
spent (its history.jsonl); a shorter one is refused.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from codesign.tasks import get_task
from sim.jsonio import read_json


def random_best_at(random_dir: Path, n: int, tasks: list[str]) -> tuple[list[float], int]:
    """Each task's best over the first generations of a random run that spent >= n task
    rollouts, and their rollout count (from history.jsonl)."""
    for line in (random_dir / "history.jsonl").read_text().splitlines():
        h = json.loads(line)
        if h["rollouts"] >= n:
            return [float(h["best_ever"][t]) for t in tasks], int(h["rollouts"])
    raise SystemExit(
        f"{random_dir}: fewer than {n} random rollouts; rerun it with a larger --budget"
    )


def compare(ga_dir: Path, random_dir: Path) -> tuple[list[dict], int, int]:
    """One row per task (chosen, random best, verdict) and both rollout counts."""
    pareto = read_json(ga_dir / "pareto.json")
    rand = read_json(random_dir / "checkpoint.json")
    if rand["spec"]["tasks"] != pareto["tasks"] or rand["truss_hash"] != pareto["truss_hash"]:
        raise SystemExit(f"{random_dir}: another truss or other tasks than {ga_dir}")
    if not rand["config"]["random_search"]:
        raise SystemExit(f"{random_dir}: not a --random-search run")
    chosen = pareto["members"][pareto["chosen"]]["objectives"]
    bests, n_rand = random_best_at(random_dir, pareto["rollouts"], pareto["tasks"])
    rows = []
    for k, task in enumerate(pareto["tasks"]):
        t = get_task(task)
        mine, best = float(chosen[task]), bests[k]
        if mine > best + t.resolution:
            verdict = "beats"
        elif mine > best:
            verdict = "beats, within resolution"
        elif mine > best - t.resolution:
            verdict = "loses, within resolution"
        else:
            verdict = "loses"
        ratio = mine / best if best > 0 and mine > 0 else float("nan")
        rows.append(
            {
                "task": task,
                "units": t.units,
                "chosen": mine,
                "random_best": best,
                "ratio": ratio,
                "verdict": verdict,
            }
        )
    return rows, pareto["rollouts"], n_rand


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    rows, n_ga, n_rand = compare(Path(argv[0]), Path(argv[1]))
    print(f"search task rollouts {n_ga}, random search {n_rand}")
    print(f"{'task':10s} {'chosen':>10s} {'random best':>12s} {'ratio':>6s}  verdict")
    for r in rows:
        print(
            f"{r['task']:10s} {r['chosen']:>10.4g} {r['random_best']:>12.4g} "
            f"{r['ratio']:>6.2f}  {r['verdict']} ({r['units']})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
