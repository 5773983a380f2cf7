"""Which stages after the GA earn their rollouts: the refinement's variants from the same GA.

    python -m bench.search_ablation RUN_DIR... [--variants a,b,...]
    python -m bench.search_ablation --table RUN_DIR...

Each RUN_DIR is a finished default `evolve` run (its checkpoint.json holds the GA's last
generation). For every variant the GA's final state is loaded and the refinement runs again
with that variant's settings and the same budget (`SearchConfig.refine_budget`), then its
pick is scored: how many tasks its robust objectives (worst over the run's worlds) reach the
floor of, how many goals its nominal float64 replay meets, and the held-out worlds' share
that meet each goal (`codesign.heldout`). Variants:

- `default`: triage, refinement of the candidates, hand-over (the search as it runs);
- `no-triage`: no screening by held postures (`screen_share` 0): the first candidates are refined;
- `ga-pick`: no refinement at all, the pick rule on the GA's front (the refinement's 40 %
  of the budget unspent);
- `rank-sum`: the default stages with the rank-sum pick rule.

Prints one row per run and variant and writes RUN_DIR/ablation.json. With `--table` it
only reads those files and prints them as one markdown table, and a last row per variant with
the totals over the runs.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from codesign.ga import GA
from codesign.heldout import held_out
from codesign.rollouts import Evaluator, replay
from codesign.search import (
    Counting,
    SearchConfig,
    Stops,
    design_files,
    hand_over,
    pick_scales,
    refine_front,
)
from codesign.tasks import get_task
from sim.jsonio import atomic_write_json, read_json
from sim.truss import load_truss

VARIANTS = {
    "default": {},
    "no-triage": {"screen_share": 0.0},
    "ga-pick": {"refine_rounds": 0},
    "rank-sum": {"rule": "rank-sum"},
}


def score_pick(truss, ga: GA, i: int, cfg: SearchConfig) -> dict:
    """Floors reached (robust), nominal goals met and held-out goal shares of member i."""
    tasks = ga.spec.tasks
    floor = pick_scales(truss, tasks)[2]
    F = ga.archive.F[i]
    worlds = cfg.eval_config(ga.seed).worlds
    cmap, seqs = design_files(truss, ga.archive.genes[i], tasks, worlds)
    nominal = {}
    for t in tasks:
        s = seqs[t]
        m = replay(truss, cmap.channels, s.pattern, t, s.seconds, cmap.contraction)[1]
        nominal[t] = bool(get_task(t).met({k: np.array([v]) for k, v in m.items()})[0])
    held = {h.task: h.met / h.worlds for h in held_out(truss, cmap, seqs)}
    return {
        "objectives": dict(zip(tasks, F.tolist(), strict=True)),
        "floors": int((F >= floor).sum()),
        "nominal_met": int(sum(nominal.values())),
        "held_out_met": held,
    }


def ablate(run: Path, names: list[str]) -> dict:
    ck = read_json(run / "checkpoint.json")
    truss = load_truss(run / "truss.json")
    base = SearchConfig(tasks=tuple(ck["spec"]["tasks"]))
    out = {}
    with Evaluator(truss, base.eval_config(ck["seed"]), workers=2) as ev:
        for name in names:
            cfg = dataclasses.replace(base, **VARIANTS[name])
            ga = GA(truss, cfg.gene_spec(), base.ga_config(), ck["seed"], ev)
            ga.load_state(ck)
            counting = Counting(ev, len(cfg.tasks))
            t0 = time.perf_counter()
            if cfg.refine_budget(ga.rollouts):
                chosen, _ = refine_front(ga, counting, cfg, Stops(), lambda s: None)
            else:
                chosen = hand_over(ga, cfg)
            out[name] = {
                **score_pick(truss, ga, chosen, cfg),
                "rollouts": counting.count,
                "seconds": time.perf_counter() - t0,
            }
            r = out[name]
            held = " ".join(f"{t} {v:.0%}" for t, v in r["held_out_met"].items())
            print(
                f"{run.name:8s} {name:14s} floors {r['floors']}/{len(cfg.tasks)}  nominal "
                f"goals {r['nominal_met']}/{len(cfg.tasks)}  held-out met: {held}  "
                f"({r['rollouts']} rollouts, {r['seconds']:.0f} s)",
                flush=True,
            )
    atomic_write_json(run / "ablation.json", out)
    return out


def table(runs: list[Path]) -> str:
    """The ablation.json of each run as markdown: floors, nominal goals, held-out shares."""
    results = {run.name: read_json(run / "ablation.json") for run in runs}
    names = [n for n in VARIANTS if any(n in r for r in results.values())]
    first = next(iter(results.values()))
    tasks = list(first[next(iter(first))]["objectives"])
    rows = [
        "| run | variant | floors | nominal goals | held-out met: " + ", ".join(tasks) + " |",
        "|---|---|---|---|---|",
    ]
    totals = {n: np.zeros(2 + len(tasks)) for n in names}
    for run, res in results.items():
        for n in names:
            if n not in res:
                continue
            r = res[n]
            held = [r["held_out_met"][t] for t in tasks]
            totals[n] += [r["floors"], r["nominal_met"], *held]
            shares = " / ".join(f"{h:.0%}" for h in held)
            rows.append(f"| {run} | {n} | {r['floors']} | {r['nominal_met']} | {shares} |")
    for n in names:
        k = sum(n in res for res in results.values())
        t = totals[n]
        shares = " / ".join(f"{h / k:.0%}" for h in t[2:])
        rows.append(
            f"| all {k} | {n} | {int(t[0])} of {k * len(tasks)} | {int(t[1])} of "
            f"{k * len(tasks)} | {shares} (mean) |"
        )
    return "\n".join(rows)


def main(argv: list[str]) -> int:
    if argv[:1] == ["--table"]:
        print(table([Path(a) for a in argv[1:]]))
        return 0
    names = list(VARIANTS)
    if "--variants" in argv:
        i = argv.index("--variants")
        names = argv[i + 1].split(",")
        argv = argv[:i] + argv[i + 2 :]
    unknown = [n for n in names if n not in VARIANTS]
    if not argv or unknown:
        print(__doc__ if not unknown else f"unknown variants {unknown}; known: {list(VARIANTS)}")
        return 2
    for run in argv:
        ablate(Path(run), names)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
