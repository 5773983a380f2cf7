"""`truss-codesign evolve TRUSS`: co-design channels and per-task valve sequences.

The search itself is `codesign.search` (its parameters are `SearchConfig`); this command maps
its options onto that, opens the evaluator and reports. Writes into --out: truss.json (the
exact truss, so that later commands find it there), checkpoint.json (every generation,
atomically), history.jsonl (one line per generation), and at the end (or on Ctrl-C, from the
last finished generation) channels.json, sequences.json, pareto.json and evolve.rrd.

Evaluation runs on a local process pool of --workers, or with --scheduler on a Dask cluster
(`codesign.cluster`); the chunks and their seeds are the same, so is the run. When the
cluster's scheduler is lost the run stops like Ctrl-C (the last generation's checkpoint and
its pick are written, no refinement) and exits with an error; --resume continues it, on the
cluster or without it.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import click

from codesign.cluster import ClusterLost, open_evaluator, parse_scheduler
from codesign.rollouts import DEFAULT_CHUNK_SIZE
from codesign.search import (
    SPECIALIST_GENERATIONS,
    SPECIALISTS,
    SearchConfig,
    format_measures,
    run_exists,
    run_search,
)
from sim.cli_errors import UserError
from sim.errors import SettingError
from sim.truss import load_truss

D = SearchConfig()  # the defaults, defined once


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _stopped_by(lost: ClusterLost, generation: int, out: Path) -> ClusterLost:
    """The error ending a run whose Dask scheduler was lost: where the run can go on."""
    if not generation:
        return ClusterLost(f"{lost}; no generation finished, nothing to resume")
    return ClusterLost(
        f"{lost}; the checkpoint of generation {generation} in {out} is "
        "intact: --resume continues (with or without --scheduler)"
    )


@click.command()
@click.argument("truss_path", metavar="TRUSS", type=click.Path(dir_okay=False))
@click.option(
    "--tasks", default=",".join(D.tasks), show_default=True, help="Comma-separated task names."
)
@click.option(
    "--budget",
    type=int,
    default=D.budget,
    show_default=True,
    help="Task rollouts per start (one design doing one task, in every world); the "
    f"GA spends {D.ga_share:.0%}, the refinement the rest.",
)
@click.option(
    "--worlds",
    type=int,
    default=D.worlds,
    show_default=True,
    help="Perturbed worlds (friction, actuator speed, start pose) every rollout also "
    "runs in; objectives are the worst over them and the nominal world.",
)
@click.option(
    "--population",
    type=int,
    default=D.population,
    show_default=True,
    help="Designs per generation pool.",
)
@click.option(
    "--generations",
    type=int,
    default=D.generations,
    help="At most this many GA generations, the specialist phase included "
    "[default: as many as the budget pays for].",
)
@click.option(
    "--specialists",
    "specialist_generations",
    type=int,
    default=D.specialist_generations,
    help="Single-task generations per task before the multi-task ones [default: "
    f"{SPECIALIST_GENERATIONS}, fewer when half the GA's share of --budget pays for fewer, or "
    "with --generations at most generations / (2 x tasks)].",
)
@click.option(
    "--starts",
    default=",".join(D.starts),
    show_default=True,
    help="One start (GA and refinement, the same seed and worlds) per specialist scheme, "
    f"comma-separated, of {', '.join(SPECIALISTS)} (apart: each task evolved alone; stages: "
    "each stage building on the last); the start whose pick meets the most goals is handed "
    "over. Each start spends --budget.",
)
@click.option(
    "--loop",
    "loop_generations",
    type=int,
    default=D.loop_generations,
    show_default=True,
    help="Generations per exploration loop (elite pool refresh).",
)
@click.option(
    "--steps",
    "n_steps",
    type=int,
    default=D.n_steps,
    show_default=True,
    help="Valve pattern rows per task sequence.",
)
@click.option(
    "--contraction/--no-contraction",
    default=D.contraction,
    show_default=True,
    help="Also evolve each beam's contraction setting.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--workers", type=int, default=2, show_default=True, help="Evaluation processes (local pool)."
)
@click.option(
    "--scheduler",
    default=None,
    help="Evaluate on a Dask cluster instead: tcp://HOST:PORT of a running `dask "
    "scheduler`, or local:N to start N worker processes here (pip install "
    "'.[cluster]').",
)
@click.option(
    "--chunk-size",
    type=int,
    default=DEFAULT_CHUNK_SIZE,
    show_default=True,
    help="Designs per evaluation chunk (one Dask task each).",
)
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True)
@click.option("--resume", is_flag=True, help="Continue the run saved in --out.")
@click.option(
    "--pick",
    "rule",
    default=D.rule,
    show_default=True,
    help="Rule ordering the front: worst-rank, rank-sum, best:TASK (the design handed "
    "over is its first among the members reaching the most task floors).",
)
@click.option(
    "--max-minutes",
    type=float,
    default=D.max_minutes,
    show_default=True,
    help="Safety stop: cut the run (resumable) at this wall time; 0 = none.",
)
@click.option(
    "--random-search", is_flag=True, help="Baseline: the whole budget on random buildable designs."
)
@click.option(
    "--refine",
    "refine_rounds",
    type=int,
    default=D.refine_rounds,
    show_default=True,
    help="Hill-climbing rounds per refined design (0 = no refinement).",
)
@click.option(
    "--refine-candidates",
    type=int,
    default=D.refine_candidates,
    show_default=True,
    help="Front members refined before the pick.",
)
@click.option("--no-rrd", is_flag=True, help="Skip evolve.rrd.")
def evolve(
    truss_path,
    tasks,
    budget,
    worlds,
    population,
    generations,
    specialist_generations,
    starts,
    loop_generations,
    n_steps,
    contraction,
    seed,
    workers,
    scheduler,
    chunk_size,
    out_dir,
    resume,
    rule,
    max_minutes,
    random_search,
    refine_rounds,
    refine_candidates,
    no_rrd,
) -> None:
    """Evolve channel maps and valve sequences of TRUSS for several tasks at once."""
    from codesign.checks import layout_problems

    truss = load_truss(truss_path)
    problems = layout_problems(truss)  # what would stop the GA, before any work
    if problems:
        raise UserError(
            f"{truss_path}: {problems[0]} (`truss-codesign check {truss_path}` lists every problem)"
        )
    names = tuple(t.strip() for t in tasks.split(",") if t.strip())
    cfg = SearchConfig(
        tasks=names,
        population=population,
        generations=generations,
        specialist_generations=specialist_generations,
        starts=tuple(t.strip() for t in starts.split(",") if t.strip()),
        loop_generations=loop_generations,
        n_steps=n_steps,
        contraction=contraction,
        budget=budget,
        worlds=worlds,
        rule=rule,
        refine_rounds=refine_rounds,
        refine_candidates=refine_candidates,
        random_search=random_search,
        max_minutes=max_minutes,
    )
    try:
        cfg.validate()
    except SettingError as e:
        raise click.BadParameter(str(e)) from None
    if scheduler is not None:
        parse_scheduler(scheduler)  # a bad address is an error line before any work
    if chunk_size < 1:
        raise click.BadParameter("at least 1", param_hint="--chunk-size")
    out = Path(out_dir)
    if run_exists(out) and not resume:
        raise click.ClickException(f"{out} already holds a run; pass --resume or another --out")
    if resume and not run_exists(out):
        raise click.ClickException(f"--resume: no checkpoint in {out}")
    out.mkdir(parents=True, exist_ok=True)
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops as cleanly as Ctrl-C
    t0 = time.monotonic()
    with open_evaluator(
        truss, cfg.eval_config(seed), workers, scheduler, chunk_size, echo=click.echo
    ) as ev:
        ga, outcome = run_search(
            truss,
            truss_path,
            cfg,
            seed,
            ev,
            out,
            resume,
            not no_rrd,
            echo=click.echo,
            warn=lambda s: click.echo(s, err=True),
            interrupts=(ClusterLost,),
        )
    lost = outcome.interrupted if isinstance(outcome.interrupted, ClusterLost) else None
    if outcome.measures is None:
        if lost is not None:
            raise _stopped_by(lost, ga.generation, out)
        click.echo("stopped before the first generation finished; nothing to write", err=True)
        raise SystemExit(130)
    if outcome.interrupted is not None:
        why = "the lost Dask scheduler" if lost is not None else "Ctrl-C"
        click.echo(
            f"stopped by {why} after generation {ga.generation}; --resume continues", err=True
        )
    elif outcome.stopped:
        click.echo(
            f"cut by --max-minutes {max_minutes:g} after generation {ga.generation}, "
            f"{ga.rollouts} GA rollouts: the run did not spend its budget",
            err=True,
        )
    click.echo(
        f"{ga.generation} generations, {ga.rollouts} GA rollouts, "
        f"{ga.evaluations} designs evaluated in {time.monotonic() - t0:.0f} s; "
        f"chosen design ({rule}) replayed in the nominal world:"
    )
    for t, m in outcome.measures.items():
        click.echo(f"  {t:10s} " + format_measures(t, m))
    click.echo(
        f"wrote {out}/truss.json, channels.json, sequences.json, pareto.json, "
        "history.jsonl" + ("" if no_rrd else ", evolve.rrd")
    )
    down = [t for t, m in outcome.measures.items() if m.get("fallen")]
    if down:
        click.echo(
            f"warning: the chosen design fell in {', '.join(down)}: it does not do "
            f"{'that task' if len(down) == 1 else 'those tasks'}",
            err=True,
        )
    if lost is not None:
        raise _stopped_by(lost, ga.generation, out)
    if outcome.interrupted is not None:
        raise SystemExit(130)
