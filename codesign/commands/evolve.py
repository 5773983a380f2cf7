"""`truss-codesign evolve TRUSS`: co-design channels and per-task valve sequences with the GA.

Writes into --out: truss.json (the exact truss, so that later commands find it there),
checkpoint.json (every generation, atomically), history.jsonl (one line per generation), and
at the end (or on Ctrl-C, from the last finished generation) channels.json, sequences.json,
pareto.json and evolve.rrd.

Evaluation runs on a local process pool of --workers, or with --scheduler on a Dask cluster
(`codesign.cluster`); the chunks and their seeds are the same, so is the run. When the
cluster's scheduler is lost the run stops like Ctrl-C (the last generation's checkpoint and
its pick are written, no refinement) and exits with an error; --resume continues it, on the
cluster or without it.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import click
import numpy as np

from codesign.cluster import ClusterLost, open_evaluator, parse_scheduler
from codesign.evaluate import DEFAULT_CHUNK_SIZE, EvalConfig, Evaluator, replay
from codesign.ga import GA, GAConfig, front_of, pick, pick_order
from codesign.gene import Gene, GeneSpec, neighbour_layouts
from codesign.refine import refine_layout, refine_sequences, screen_held
from codesign.symmetry import half_graph
from codesign.tasks import fell, get_task, show_objective
from export.design_files import (
    Sequence,
    channel_map,
    save_channels,
    save_design_truss,
    save_sequences,
)
from sim.jsonio import atomic_write_json, read_json
from sim.truss import Truss, load_truss

PARETO_FORMAT = "truss-pareto/1"
DEFAULT_TASKS = "forward,turn_left,lower,tilt"
GA_SHARE = 0.6  # of --max-minutes for the GA; the rest is kept for refinement and replays
DEFAULT_SPECIALIST_GENERATIONS = 16  # per task (GAConfig's own default is 0: none)
DEFAULT_SPECIALIST_EXTRA = 0  # more for a task whose specialists are still below its floor
CANDIDATE_SHARE = 0.6  # of the refinement time for the candidates; the rest for the pick
SCREEN_SHARE = 0.25  # of the candidates' time: screening more front members' held postures
RESTARTS = 128  # random sequences per task tried on each refined candidate first
POLISH_RESTARTS = 256  # random sequences per task tried on the pick before its polish
POLISH_STARTS = 3  # climbs per task in the polish (its best sequence and two restarts)
# With --layout-moves: the share of the time after the candidates for moving the pick's layout
LAYOUT_SHARE = 0.5
LAYOUT_VERIFY = 2  # neighbouring layouts of the pick refined per round of its layout moves
LAYOUT_RESTARTS = 32  # random sequences per task tried on each of them first


def pick_scales(truss: Truss, tasks: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    """Each task's objective resolution, `enough` value and floor on truss, for pick rules."""
    ts = [get_task(t) for t in tasks]
    return (np.array([t.resolution for t in ts]), np.array([t.enough for t in ts]),
            np.array([t.floor_for(truss) for t in ts]))  # fmt: skip


def design_files(truss: Truss, gene: Gene, tasks: tuple[str, ...]):
    """ChannelMap and per-task Sequences of one gene."""
    hg = half_graph(truss)
    con = None if gene.contraction is None else hg.expand_beams(gene.contraction, fill=1)
    cmap = channel_map(truss, hg.expand(gene.half), con)
    seqs = {
        t: Sequence(gene.sequences[k], get_task(t).seconds, truss.step_seconds)
        for k, t in enumerate(tasks)
    }
    return cmap, seqs


def _history_lines(path: Path, upto: int) -> list[str]:
    if not path.exists():
        return []
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    return [ln for ln in lines if json.loads(ln)["generation"] <= upto]


def write_results(
    out: Path,
    truss: Truss,
    ga: GA,
    rule: str,
    rrd: bool = True,
    chosen_index: int | None = None,
    refinement: list[dict] | None = None,
) -> dict:
    """Write channels and sequences of the chosen front member (by `rule` unless given),
    pareto.json and evolve.rrd. Returns the chosen design's replayed measures per task."""
    tasks = ga.spec.tasks
    front = ga.archive
    i = (
        pick(front.F, tasks, rule, *pick_scales(ga.truss, tasks))
        if chosen_index is None
        else chosen_index
    )
    chosen = front.genes[i]
    cmap, seqs = design_files(truss, chosen, tasks)
    save_channels(out / "channels.json", truss, cmap)
    save_sequences(out / "sequences.json", truss, cmap, seqs)
    members = []
    for g, f in zip(front.genes, front.F, strict=True):
        cm, sq = design_files(truss, g, tasks)
        members.append({
            "objectives": dict(zip(tasks, f.tolist(), strict=True)),
            "channels": cm.channels.tolist(),
            "contraction": None if cm.contraction is None else cm.contraction.tolist(),
            "sequences": {t: s.pattern.astype(int).tolist() for t, s in sq.items()},
        })  # fmt: skip
    measures = {}
    trajs = {}
    for t in tasks:
        trajs[t], measures[t] = replay(truss, cmap.channels, seqs[t].pattern, t,
                                       contraction=cmap.contraction)  # fmt: skip
    atomic_write_json(out / "pareto.json", {
        "format": PARETO_FORMAT,
        "truss_hash": truss.hash,
        "tasks": list(tasks),
        "units": {t: get_task(t).units for t in tasks},
        "generations": ga.generation,
        "evaluations": ga.evaluations,
        "pick_rule": rule,
        "chosen": i,
        "chosen_replay": measures,
        "refinement": refinement or [],
        "members": members,
    })  # fmt: skip
    if rrd:
        _write_rrd(out / "evolve.rrd", truss, out / "history.jsonl", cmap, trajs)
    return measures


def _write_rrd(path: Path, truss: Truss, history: Path, cmap, trajs: dict) -> None:
    """Objective curves per generation and the chosen design performing each task."""
    import rerun as rr

    rec = rr.RecordingStream("truss-evolve")
    rec.save(str(path))
    for ln in _history_lines(history, 10**9):
        h = json.loads(ln)
        rec.set_time("generation", sequence=h["generation"])
        for t, s in h["objectives"].items():
            rec.log(f"objectives/{t}/best", rr.Scalars(s["best"]))
            rec.log(f"objectives/{t}/median", rr.Scalars(s["median"]))
    try:
        from sim.rrlog import log_ground, log_trajectory
    except ImportError:
        log_trajectory = None
    if log_trajectory is not None:
        rec.reset_time()  # replays live on their own sim_time timeline, not at a generation
        log_ground(rec)
        for t, traj in trajs.items():
            log_trajectory(rec, truss, traj, cmap.channels, entity=f"replay/{t}")
    rec.flush()


def _refine(
    ga: GA,
    ev: Evaluator,
    rule: str,
    rounds: int,
    n_cand: int,
    deadline: float,
    layout_moves: bool = False,
) -> tuple[int, list[dict]]:
    """Refine `n_cand` candidates: the front's best design on each task, then the rule's
    first picks (each refined design replaces its original; together they get
    `CANDIDATE_SHARE` of the time left before `deadline`, monotonic seconds, inf = none).
    Triage first (when a posture task is asked): every candidate tries every held valve
    state on the posture tasks (`screen_held`: the posture fewest front members reach first,
    the next only when a held state reached its floor), then so do the other front members,
    nearest that scarcest posture first, for `SCREEN_SHARE` of the candidates' time. Those that then
    reach every posture floor (the candidates when none does) go on: `RESTARTS` random
    sequences per task, then hill climbing, each with an equal share of the time. Why: on
    the table a layout that cannot hold the tabletop 20 % lower never gets there by
    climbing, and the pick needs it; the one candidate that could (seed 0, 0.155 m) ran out
    of time 1.4 degrees short of the turn floor while five that could not lower took the
    other five sixths. And the front's best lowering layouts are not its best walkers: on
    seed 0 the 16th member screened (lowering 0.016 m with its own sequence, 0.115 m held)
    walked 1.10-1.17 m once refined and polished, the candidates' one lowering layout 0.86 m.
    Then drop front members the refined ones now
    dominate and pick again from the whole front. With `layout_moves`, move
    the pick's layout (`refine_layout`, `LAYOUT_SHARE` of the time left: each round screens
    every one-move neighbour with the pick's sequences and refines the `LAYOUT_VERIFY` most
    promising, `LAYOUT_RESTARTS` random sequences per task first), pick again, and polish
    the pick for the rest of the time: `POLISH_RESTARTS` more random sequences per task, then
    `POLISH_STARTS` climbs per task with single and paired flips. Why the layout moves: the
    table's one lowering layout of a run walked 0.69 m at best, while a neighbour one
    channel move away, lowering as well, walked 0.81 m and another 0.85 m once re-tuned
    (offline, seed 0's committed design). A task's best layout is a
    candidate because random restarts often give it good sequences for the other tasks (the
    table's best lowering layout also walks 0.68 m with one of 512 random gaits)."""
    tasks = ga.spec.tasks
    scales = pick_scales(ga.truss, tasks)

    def choose() -> int:  # the rule's pick; with layout moves, nearest its floors first
        return pick(ga.archive.F, tasks, rule, *scales, nearest=layout_moves)

    ranked = pick_order(ga.archive.F, tasks, rule, *scales, nearest=layout_moves).tolist()
    firsts = [int(np.argmax(ga.archive.F[:, k])) for k in range(len(tasks))]
    order = list(dict.fromkeys(firsts + ranked))[:n_cand]
    floor = scales[2]
    pose = [k for k, t in enumerate(tasks) if get_task(t).pose]
    reached = (ga.archive.F >= floor).sum(axis=0)
    postures = tuple(sorted(pose, key=lambda k: (reached[k], k)))  # the scarcest first
    if postures:  # the rest of the front, nearest the scarcest posture first, may be screened
        by_posture = np.argsort(-ga.archive.F[:, postures[0]], kind="stable").tolist()
        order += [i for i in by_posture if i not in order]
    records: list[dict] = []  # as they ran
    now = time.monotonic()
    share_end = now + CANDIDATE_SHARE * (deadline - now)
    screen_end = now + SCREEN_SHARE * (share_end - now)

    def refine(i: int, n: int, until: float, label: str, how=refine_sequences, stream=None,
               **kw) -> None:  # fmt: skip
        before = ga.archive.F[i].copy()
        gene, F, used, log = how(
            ga.archive.genes[i], before, tasks, ev, ga.seed + (n if stream is None else stream),
            should_stop=lambda: time.monotonic() > until, **kw,
        )  # fmt: skip
        ga.archive.genes[i], ga.archive.F[i] = gene, F
        ga.evaluations += used
        ga.best_ever = np.maximum(ga.best_ever, F)
        records.extend({"candidate": n + 1, **r} for r in log)
        pairs = "  ".join(f"{t} {show_objective(t, a)}->{show_objective(t, b)}"
                          for t, a, b in zip(tasks, before, F, strict=True))  # fmt: skip
        click.echo(f"{label} ({len(log)} rounds, {used} evaluations): {pairs}")

    screened = []  # triage: which candidates (and other front members) hold the postures
    for n, i in enumerate(order):
        if n >= n_cand and (not postures or time.monotonic() > screen_end):
            break
        if postures:  # without a posture task there is no held state to screen
            refine(i, n, share_end, f"held states of candidate {n + 1}", how=screen_held,
                   floor=floor, order=postures)  # fmt: skip
        screened.append(i)
    holds = [n for n, i in enumerate(screened) if (ga.archive.F[i, pose] >= floor[pose]).all()]
    if postures and holds:  # (without a posture task every candidate "holds")
        names = ", ".join(str(n + 1) for n in holds)
        click.echo(f"candidate{'s' * (len(holds) > 1)} {names} of {len(screened)} reach"
                   f"{'es' * (len(holds) == 1)} every posture floor with a held state: "
                   f"only {'they are' if len(holds) > 1 else 'it is'} refined further")  # fmt: skip
    elif postures:
        holds = list(range(min(n_cand, len(screened))))
        click.echo("no candidate reaches every posture floor with a held state: "
                   f"the first {len(holds)} are refined")  # fmt: skip
    for m, n in enumerate(holds):
        until = time.monotonic() + (share_end - time.monotonic()) / (len(holds) - m)
        refine(order[n], n, until, f"refined candidate {n + 1}", rounds=rounds,
               restarts=RESTARTS, held=False, mirror_pairs=ga.truss.mirror_pairs)  # fmt: skip
    refined = {ga.archive.genes[order[n]].key() for n in holds}
    ga.archive = front_of(ga.archive, len(ga.archive), ga.rng, ga.floor)  # drop what it beat
    chosen = choose()
    if ga.archive.genes[chosen].key() not in refined:
        click.echo("note: the final pick is a front member that was not refined")
    if layout_moves and time.monotonic() < deadline:
        until = time.monotonic() + LAYOUT_SHARE * (deadline - time.monotonic())
        refine(chosen, len(screened) + 1, until, "moved the pick's layout", how=refine_layout,
               stream=n_cand + 1, rounds=rounds,
               neighbours=lambda half: neighbour_layouts(ga.hg, half),
               scales=scales, rule=rule, verify=LAYOUT_VERIFY,
               deadline=until, restarts=LAYOUT_RESTARTS,
               mirror_pairs=ga.truss.mirror_pairs)  # fmt: skip
        ga.archive = front_of(ga.archive, len(ga.archive), ga.rng, ga.floor)
        chosen = choose()
    if time.monotonic() < deadline:
        refine(chosen, len(screened), deadline, "polished the pick", stream=n_cand,
               rounds=rounds, pairs=True, held=False,
               restarts=POLISH_RESTARTS, starts=POLISH_STARTS,
               mirror_pairs=ga.truss.mirror_pairs)  # fmt: skip
        ga.archive = front_of(ga.archive, len(ga.archive), ga.rng, ga.floor)
        chosen = choose()
    return chosen, records


def all_fell(h: dict) -> bool:
    """Whether every design of a generation (its history record `h`) fell in every task it
    was scored on: its best objective is each task's fall penalty."""
    objectives = h["objectives"]
    return bool(objectives) and all(bool(fell(t, o["best"])) for t, o in objectives.items())


def fall_warning(truss: Truss, path: str, generation: int) -> str:
    """The warning when a whole generation fell, with the settle test's verdict on the truss
    (a truss that collapses standing makes every design fall)."""
    from codesign.checks import settle_test

    st = settle_test(truss)
    verdict = st.problem() or f"it passes ({st.summary()})"
    return (f"warning: every design of generation {generation} fell in every task; the settle "
            f"test of {path}: {verdict}; `truss-codesign check {path}` says what is wrong "
            "with the truss")  # fmt: skip


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _stopped_by(lost: ClusterLost, generation: int, out: Path) -> ClusterLost:
    """The error ending a run whose Dask scheduler was lost: where the run can go on."""
    if not generation:
        return ClusterLost(f"{lost}; no generation finished, nothing to resume")
    return ClusterLost(f"{lost}; the checkpoint of generation {generation} in {out} is "
                       "intact: --resume continues (with or without --scheduler)")  # fmt: skip


def _line(h: dict, total: int, dt: float) -> str:
    best = "  ".join(f"{t} {show_objective(t, v)}" for t, v in h["best_ever"].items()
                     if v is not None)  # fmt: skip
    phase = "" if h.get("phase", "multi-task") == "multi-task" else f" [{h['phase']}]"
    return (f"gen {h['generation']:4d}/{total}{phase}  evals {h['evaluations']:6d} "
            f"(rollouts {h.get('rollouts', 0)})  best: {best}  "
            f"front {h['front']}  {dt:.1f} s")  # fmt: skip


@click.command()
@click.argument("truss_path", metavar="TRUSS", type=click.Path(dir_okay=False))
@click.option(
    "--tasks", default=DEFAULT_TASKS, show_default=True, help="Comma-separated task names."
)
@click.option(
    "--population",
    type=int,
    default=GAConfig.population,
    show_default=True,
    help="Designs per generation pool.",
)
@click.option(
    "--generations",
    type=int,
    default=GAConfig.generations,
    show_default=True,
    help="Multi-task generations (after the specialist phase).",
)
@click.option(
    "--specialists",
    "specialist_generations",
    type=int,
    default=DEFAULT_SPECIALIST_GENERATIONS,
    show_default=True,
    help="Single-task generations per task before the multi-task loops (0 = none).",
)
@click.option(
    "--specialist-extra",
    type=int,
    default=DEFAULT_SPECIALIST_EXTRA,
    show_default=True,
    help="At most this many more single-task generations for a task whose best is still "
    "below its floor (stops as soon as it reaches it).",
)
@click.option(
    "--loop",
    "loop_generations",
    type=int,
    default=20,
    show_default=True,
    help="Generations per exploration loop (elite pool refresh).",
)
@click.option(
    "--steps",
    "n_steps",
    type=int,
    default=4,
    show_default=True,
    help="Valve pattern rows per task sequence.",
)
@click.option(
    "--contraction/--no-contraction",
    default=False,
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
    help="Evaluate on a Dask cluster instead: tcp://HOST:PORT of a running `dask scheduler`, "
    "or local:N to start N worker processes here (pip install '.[cluster]').",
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
    default="worst-rank",
    show_default=True,
    help="Rule choosing the design from the front: worst-rank, rank-sum, best:TASK.",
)
@click.option(
    "--max-minutes",
    type=float,
    default=14.0,
    show_default=True,
    help="Stop cleanly (resumable) before this wall time; 0 = no limit.",
)
@click.option(
    "--feasible-first",
    is_flag=True,
    help="Multi-task survival by constrained domination on the tasks' floors (see codesign/ga.py).",
)
@click.option("--random-search", is_flag=True, help="Baseline: only random buildable designs.")
@click.option(
    "--refine",
    "refine_rounds",
    type=int,
    default=16,
    show_default=True,
    help="Rounds of per-task sequence hill climbing on the chosen design (0 = off).",
)
@click.option(
    "--refine-candidates",
    type=int,
    default=6,
    show_default=True,
    help="How many of the rule's first picks to refine before the final pick.",
)
@click.option(
    "--layout-moves",
    is_flag=True,
    help="After the candidates, move the pick's channel layout one channel at a time, "
    "re-tuning the sequences of the most promising neighbours (see codesign/refine.py).",
)
@click.option("--no-rrd", is_flag=True, help="Skip evolve.rrd.")
def evolve(truss_path, tasks, population, generations, specialist_generations, specialist_extra,
           loop_generations,
           n_steps, contraction, seed, workers, scheduler, chunk_size, out_dir, resume, rule,
           max_minutes,
           feasible_first, random_search, refine_rounds, refine_candidates, layout_moves,
           no_rrd) -> None:  # fmt: skip
    """Evolve channel maps and valve sequences of TRUSS for several tasks at once."""
    from codesign.checks import layout_problems
    from codesign.cli import UserError

    truss = load_truss(truss_path)
    problems = layout_problems(truss)  # what would stop the GA, before any work
    if problems:
        raise UserError(f"{truss_path}: {problems[0]} (`truss-codesign check {truss_path}` "
                        "lists every problem)")  # fmt: skip
    names = tuple(t.strip() for t in tasks.split(",") if t.strip())
    for t in names:
        get_task(t)
    if population < 4:
        raise click.BadParameter("at least 4", param_hint="--population")
    if specialist_generations < 0 or specialist_extra < 0:
        raise click.BadParameter("must be >= 0", param_hint="--specialists / --specialist-extra")
    pick(np.zeros((1, len(names))), names, rule)  # reject a bad rule before hours of work
    if scheduler is not None:
        parse_scheduler(scheduler)  # a bad address is an error line before any work
    if chunk_size < 1:
        raise click.BadParameter("at least 1", param_hint="--chunk-size")
    out = Path(out_dir)
    ckpt = out / "checkpoint.json"
    if ckpt.exists() and not resume:
        raise click.ClickException(f"{out} already holds a run; pass --resume or another --out")
    spec = GeneSpec(tasks=names, n_steps=n_steps, evolve_contraction=contraction)
    cfg = GAConfig(population=population, generations=generations,
                   loop_generations=loop_generations, random_search=random_search,
                   specialist_generations=specialist_generations,
                   specialist_extra=specialist_extra, feasible_first=feasible_first)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    hist = out / "history.jsonl"
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops as cleanly as Ctrl-C
    lost: ClusterLost | None = None
    with open_evaluator(truss, EvalConfig(names), workers, scheduler, chunk_size,
                        echo=click.echo) as ev:  # fmt: skip
        ga = GA(truss, spec, cfg, seed, ev)
        if resume:
            if not ckpt.exists():
                raise click.ClickException(f"--resume: no checkpoint in {out}")
            ga.load_state(read_json(ckpt))
            kept = _history_lines(hist, ga.generation)
            hist.write_text("".join(ln + "\n" for ln in kept))
            click.echo(f"resuming at generation {ga.generation} ({ga.evaluations} evaluations)")
        else:
            hist.write_text("")
        save_design_truss(out, truss)  # the folder is self-contained: later commands find it
        t0 = time.monotonic()
        last = 0.0
        stopped = ""
        warned = False
        try:
            while ga.generation < ga.total_generations:
                elapsed = time.monotonic() - t0
                if max_minutes > 0 and elapsed + last > max_minutes * 60 * GA_SHARE:
                    stopped = f"the GA's share ({GA_SHARE:.0%}) of --max-minutes {max_minutes:g}"
                    break
                g0 = time.monotonic()
                h = ga.step()
                with hist.open("a") as f:
                    f.write(json.dumps(h) + "\n")
                atomic_write_json(ckpt, ga.state(), indent=None)
                last = time.monotonic() - g0
                click.echo(_line(h, ga.total_generations, last))
                if not warned and all_fell(h):
                    warned = True
                    click.echo(fall_warning(truss, truss_path, h["generation"]), err=True)
        except (KeyboardInterrupt, ClusterLost) as e:
            stopped = "Ctrl-C"
            if isinstance(e, ClusterLost):
                lost, stopped = e, "the lost Dask scheduler"
            if ckpt.exists():  # drop the half-done generation
                ga.load_state(read_json(ckpt))
            else:
                ga.archive = ga.archive.take(np.zeros(0, dtype=np.int64))
        if not len(ga.archive):
            if lost is not None:
                raise _stopped_by(lost, ga.generation, out)
            click.echo("stopped before the first generation finished; nothing to write", err=True)
            raise SystemExit(130)
        if stopped:
            click.echo(f"stopped by {stopped} after generation {ga.generation}; "
                       "--resume continues", err=True)  # fmt: skip
        chosen, log = None, None
        if not stopped.startswith(("Ctrl-C", "the lost")) and refine_rounds > 0:
            snapshot = (list(ga.archive.genes), ga.archive.F.copy(), ga.evaluations)
            try:
                deadline = t0 + max_minutes * 60 if max_minutes > 0 else float("inf")
                chosen, log = _refine(
                    ga, ev, rule, refine_rounds, refine_candidates, deadline, layout_moves
                )
            except (KeyboardInterrupt, ClusterLost) as e:
                stopped = "Ctrl-C"
                if isinstance(e, ClusterLost):
                    lost = e
                ga.archive.genes, ga.archive.F, ga.evaluations = snapshot
                click.echo("refinement interrupted; writing the GA's pick", err=True)
    measures = write_results(out, truss, ga, rule, not no_rrd, chosen, log)
    click.echo(f"{ga.generation} generations, {ga.evaluations} designs evaluated "
               f"({ga.rollouts} task rollouts by the GA) in "
               f"{time.monotonic() - t0:.0f} s; chosen design ({rule}) replayed:")  # fmt: skip
    for t, m in measures.items():
        click.echo(f"  {t:10s} " + format_measures(t, m))
    click.echo(f"wrote {out}/truss.json, channels.json, sequences.json, pareto.json, "
               "history.jsonl" + ("" if no_rrd else ", evolve.rrd"))  # fmt: skip
    down = [t for t, m in measures.items() if m.get("fallen")]
    if down:
        click.echo(f"warning: the chosen design fell in {', '.join(down)}: it does not do "
                   f"{'that task' if len(down) == 1 else 'those tasks'}", err=True)  # fmt: skip
    if lost is not None:
        raise _stopped_by(lost, ga.generation, out)
    if stopped == "Ctrl-C":
        raise SystemExit(130)


def format_measures(task: str, m: dict[str, float]) -> str:
    """One line of a task's physical measures."""
    keys = ["objective", "forward_m", "heading_deg", "max_abs_heading_deg", "tilt_deg",
            "max_tilt_deg", "drop_m", "held_drop_m", "drop_frac", "clearance_m"]  # fmt: skip
    extra = [k for k in m if k.endswith("_error_deg") or k == "forward_m_per_min"]
    parts = [f"{k}={m[k]:.3f}" for k in keys + extra if k in m]
    if "objective" in m and fell(task, m["objective"]):
        parts[0] = "objective=fell"  # the fall penalty is no score
    parts.append("FALLEN" if m.get("fallen") else "standing")
    return " ".join(parts)
