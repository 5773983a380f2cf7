"""The default search over several seeds: each seed's pick against the table's targets, in the
nominal replay and over held-out worlds.

    python -m bench.seeds OUT [SEEDS...] [--truss PATH] [--level L] [-- EVOLVE OPTIONS...]

Runs `truss-codesign evolve TRUSS --seed S --out OUT/seedS` for every seed whose folder holds
no pareto.json yet (seeds 0-7 by default), timing each, then prints one row per seed: wall
time, rollouts, each task's nominal replay (as `truss-codesign simulate` plays it: a turn up
to its stop; met or missed against `Task.goal`) and, over the 50 held-out worlds of
`truss-codesign evaluate`, played as it plays them (a turn on to its time limit, its last row
held: `codesign.heldout`), the falls and the share of worlds that meet each goal, and
forward's mean travel against its nominal one.
OUT/seeds.json keeps the figures. With `--level L` the walking tasks keep the tabletop within
L degrees instead of the default (`bench.level_tradeoff`), in the search and in the figures.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.level_tradeoff import use_level
from codesign.heldout import held_out
from codesign.tasks import get_task
from export.design_files import load_design_channels, load_sequences
from sim.jsonio import atomic_write_json, read_json

BIN = Path(sys.executable).parent


def run_seed(
    truss: str, seed: int, out: Path, extra: list[str], level: str | None = None
) -> tuple[float, float]:
    """One evolve run into `out` (through `bench.level_tradeoff` with a level limit); its
    wall time and CPU time (all its processes) in seconds. The CPU time says what the run
    cost when other work shared the machine."""
    options = ["--seed", str(seed), "--no-rrd", *extra]
    if level is None:
        args = [str(BIN / "truss-codesign"), "evolve", truss, "--out", str(out), *options]
    elif truss == "examples/table.json":
        args = [sys.executable, "-m", "bench.level_tradeoff", level, str(out), *options]
    else:
        raise SystemExit("--level runs the table (examples/table.json) only")
    t0, c0 = time.perf_counter(), _children_cpu()
    with (out.parent / f"{out.name}.log").open("w") as log:
        subprocess.run(args, check=True, stdout=log, stderr=subprocess.STDOUT)
    return time.perf_counter() - t0, _children_cpu() - c0


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def summarize(folder: Path) -> dict:
    """The figures of one finished run folder."""
    truss, cmap, _ = load_design_channels(folder)
    seqs = load_sequences(folder / "sequences.json", truss, cmap)
    pareto = read_json(folder / "pareto.json")
    replay = pareto["chosen_replay"]
    rows = {}
    for h in held_out(truss, cmap, seqs):
        nominal = replay[h.task]  # as `simulate` replays it: a turn up to its stop
        rows[h.task] = {
            "nominal_met": bool(
                get_task(h.task).met({k: np.array([v]) for k, v in nominal.items()})[0]
            ),
            "nominal_objective": nominal["objective"],
            "deployed_nominal_met": h.nominal_met,
            "held_out_falls": h.falls,
            "held_out_met": h.met / h.worlds,
            "forward_mean_m": None if np.isnan(h.forward_mean_m) else h.forward_mean_m,
            "forward_nominal_m": None if np.isnan(h.forward_nominal_m) else h.forward_nominal_m,
            "max_tilt_deg": replay[h.task]["max_tilt_deg"],
            "robust_objective": pareto["members"][pareto["chosen"]]["objectives"][h.task],
            "seconds": seqs[h.task].seconds,
        }
    return {"rollouts": pareto["rollouts"], "generations": pareto["generations"], "tasks": rows}


def table(results: dict[int, dict]) -> str:
    """Markdown rows: per seed and task, nominal and held-out figures."""
    lines = [
        "| seed | wall (CPU) | task | plays | nominal | met | largest tilt | held-out falls "
        "| held-out met |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for seed, r in sorted(results.items()):
        for t, x in r["tasks"].items():
            extra = ""
            if x["forward_mean_m"] is not None:
                ratio = (
                    x["forward_mean_m"] / x["forward_nominal_m"] if x["forward_nominal_m"] else 0
                )
                extra = f" (mean {x['forward_mean_m']:.3f} m = {ratio:.0%} of nominal)"
            lines.append(
                f"| {seed} | {r.get('wall_s', float('nan')) / 60:.1f} min "
                f"({r.get('cpu_s', float('nan')) / 60:.1f}) | {t} | {x.get('seconds', 0):g} s | "
                f"{x['nominal_objective']:.3f} | {'met' if x['nominal_met'] else 'MISSED'} | "
                f"{x['max_tilt_deg']:.1f} deg | {x['held_out_falls']} | "
                f"{x['held_out_met']:.0%}{extra} |"
            )
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1 :]
    truss, level = "examples/table.json", None
    if "--truss" in argv:
        i = argv.index("--truss")
        truss = argv[i + 1]
        argv = argv[:i] + argv[i + 2 :]
    if "--level" in argv:
        i = argv.index("--level")
        level = argv[i + 1]
        argv = argv[:i] + argv[i + 2 :]
        use_level(level)
    if not argv:
        print(__doc__)
        return 2
    out = Path(argv[0])
    seeds = [int(s) for s in argv[1:]] or list(range(8))
    out.mkdir(parents=True, exist_ok=True)
    saved = out / "seeds.json"
    results = {int(k): v for k, v in (read_json(saved).items() if saved.exists() else [])}
    for s in seeds:
        folder = out / f"seed{s}"
        wall = results.get(s, {}).get("wall_s")
        cpu = results.get(s, {}).get("cpu_s")
        if not (folder / "pareto.json").exists():
            wall, cpu = run_seed(truss, s, folder, extra, level)
        nan = float("nan")
        results[s] = {
            **summarize(folder),
            "wall_s": nan if wall is None else wall,
            "cpu_s": nan if cpu is None else cpu,
        }
        atomic_write_json(saved, {str(k): v for k, v in results.items()})
        print("\n".join(table({s: results[s]}).splitlines()[2:]), flush=True)
    print(table({s: results[s] for s in seeds}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
