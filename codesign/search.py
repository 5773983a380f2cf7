"""The co-design search behind `truss-codesign evolve`: the GA, then the refinement of its
front, then the pick, all within one budget of work, once per start.

Starts (`SearchConfig.starts`): the search runs one start per specialist scheme (the
specialists evolved apart, and in stages that build on each other: `codesign.ga`), with the
same seed and worlds, one after the other, each spending the budget, and hands over the start
whose pick meets the most task goals in every world of the run, then in the nominal one (the
first start on a tie; `goals_met`, float64 replays). The two schemes find layouts that do
every task on different seeds (docs/experiments.md). Without a specialist phase every scheme
is the same run, and the search has one start.

The budget counts task rollouts: one design doing one task, in every world of the run (the
nominal one and `SearchConfig.worlds` perturbed ones, `codesign.worlds.draw_worlds`, fixed per
run and drawn from its seed). Rollouts the GA remembers (`GA` reuse) cost nothing. The GA
runs its generations until its share of the budget (`ga_share`) is spent (checked when a
generation ends; a share spent in the specialist phase closes it with the best specialists
so far as the front) or its generations are done; the refinement
then gets `(1 - ga_share) / ga_share` rollouts for every one the GA spent, so a small GA gets
a small refinement. Every stop is checked between two evaluation batches, by count, so the
same seed gives the same design on any machine, under any load, with any worker count.
`max_minutes` is only a safety stop: when it cuts the run, the run says so and writes the
best it has.

The objective of a design on a task is the worst over the run's worlds, and a fall in any
world is a fall (`codesign.rollouts.worst_over_worlds`).

Refinement (`refine_front`), after the GA:
- candidates: the front's best design on each task, then the pick rule's first picks;
- triage, when a posture task is asked: every candidate tries every held valve state on the
  posture tasks (`refine.screen_held`: the posture fewest front members reach first, the next
  only when a held state reached its floor), then so do the other front members, nearest that
  scarcest posture first, for `screen_share` of the refinement's rollouts. Only those that then
  reach every posture floor (the first candidates when none does) are refined: a layout that
  cannot hold a posture never gets there by climbing;
- refinement of those: `restarts` random sequences per task, then hill climbing
  (`refine.refine_sequences`), each an equal share of the refinement's rollouts;
- the refinement only asks which candidate sequence beats a task's current one, so a
  candidate that cannot in the nominal world is not run in the others
  (`rollouts.Evaluator.above`); it still counts as one rollout, so the run is the same
  whatever the saving;
- the hand-over (`hand_over`): once what the refined designs dominate is dropped from the
  front, of the members reaching the most task floors, the pick rule's first.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from codesign.ga import GA, GAConfig, front_of, pick, pick_order
from codesign.gene import Gene, GeneSpec
from codesign.half_graph import half_graph
from codesign.heldout import played_in
from codesign.refine import judge, refine_sequences, screen_held
from codesign.rollouts import EvalConfig, replay, sequence_seconds
from codesign.tasks import fell, get_task, show_objective
from codesign.worlds import NOMINAL, EpisodeDraw, draw_worlds
from export.design_files import (
    Sequence,
    channel_map,
    save_channels,
    save_design_truss,
    save_sequences,
)
from sim.errors import SettingError
from sim.jsonio import FileFormatError, atomic_write_bytes, atomic_write_json, read_json
from sim.truss import Truss

PARETO_FORMAT = "truss-pareto/1"
DEFAULT_TASKS = ("forward", "turn_left", "lower", "tilt")
SPECIALISTS = ("apart", "stages")  # how a start's specialists evolve (`codesign.ga`)
SPECIALIST_GENERATIONS = 16  # per task, when the budget alone bounds the GA and pays for it
POSTURE_SCREEN_SHARE = 0.25  # of the GA's share: the most one posture task's screen spends


@dataclass(frozen=True)
class SearchConfig:
    """Everything `evolve` searches with; the CLI maps its options onto these fields."""

    tasks: tuple[str, ...] = DEFAULT_TASKS
    population: int = 64
    """Designs per generation pool."""
    generations: int | None = None
    """GA generations in all, the specialist phase included; None = until the GA's share of
    the budget is spent."""
    specialist_generations: int | None = None
    """Single-task generations per task first. None = 16, as many as half the GA's share of
    the budget pays for when that is fewer (one costs about population / 2 rollouts), or with
    `generations` at most generations // (2 x tasks): a short or small run is mostly
    multi-task."""
    loop_generations: int = 20
    """Generations per exploration loop (elite pool refresh)."""
    n_steps: int = 4
    """Valve pattern rows per task sequence."""
    contraction: bool = False
    """Also evolve each beam's contraction setting."""
    starts: tuple[str, ...] = SPECIALISTS
    """One start (GA and refinement, the same seed and worlds) per specialist scheme of
    `SPECIALISTS`; the search hands over the start whose pick meets the most goals."""
    budget: int = 8000
    """Task rollouts per start (one design on one task, in all its worlds)."""
    worlds: int = 4
    """Perturbed worlds each rollout also runs in (0 = the nominal world only)."""
    ga_share: float = 0.6
    """Of the budget for the GA; the refinement gets the rest, in proportion to what the GA
    spent."""
    rule: str = "worst-rank"
    """Pick rule: worst-rank, rank-sum or best:TASK (`ga.pick_order`)."""
    refine_rounds: int = 16
    """Hill-climbing rounds per refined design (0 = no refinement)."""
    refine_candidates: int = 6
    """Front members refined before the pick."""
    screen_share: float = 0.25
    """Of the refinement's rollouts for screening held postures (0 = no triage)."""
    restarts: int = 128
    """Random sequences per task tried on each refined candidate first."""
    random_search: bool = False
    """Baseline: the whole budget on random buildable designs, no refinement."""
    max_minutes: float = 0.0
    """Safety stop in wall minutes (0 = none); a run it cuts says so."""

    def validate(self) -> None:
        """Raise SettingError naming the first setting out of range."""
        for t in self.tasks:
            if get_task(t).takes_goal:
                raise SettingError(
                    f"tasks: {t!r} takes a goal, which no open-loop sequence can: it is trained "
                    "on an evolved design (`truss-codesign train DIR --task goto`), not evolved"
                )
        if not self.tasks:
            raise SettingError("tasks: at least one")
        bad = [s for s in self.starts if s not in SPECIALISTS]
        if bad or not self.starts or len(set(self.starts)) < len(self.starts):
            raise SettingError(
                f"starts: {','.join(self.starts)!r}, distinct names of {', '.join(SPECIALISTS)}"
            )
        checks = [
            ("population", self.population >= 4, "at least 4"),
            ("generations", self.generations is None or self.generations >= 1, "at least 1"),
            ("specialists", (self.specialist_generations or 0) >= 0, "must be >= 0"),
            ("budget", self.budget >= 1, "at least 1"),
            ("worlds", self.worlds >= 0, "must be >= 0"),
            ("ga_share", 0 < self.ga_share <= 1, "in (0, 1]"),
            ("refine", self.refine_rounds >= 0, "must be >= 0"),
            ("refine_candidates", self.refine_candidates >= 0, "must be >= 0"),
            ("max_minutes", self.max_minutes >= 0, "must be >= 0"),
        ]
        for name, ok, want in checks:
            if not ok:
                raise SettingError(f"{name}: {getattr(self, name, None)!r}, {want}")
        pick(np.zeros((1, len(self.tasks))), self.tasks, self.rule)  # a bad rule, before work

    def schedule(self) -> tuple[int, int]:
        """(specialist generations per task, multi-task generations cap)."""
        K = len(self.tasks)
        if self.generations is None:
            S = self.specialist_generations
            if S is None:  # at most half the GA's share: a small budget is a small run
                children = self.population - self.population // 2
                S = min(SPECIALIST_GENERATIONS, self.ga_budget // (2 * K * children))
            return S, 10**9
        S = self.specialist_generations
        if S is None:
            S = min(SPECIALIST_GENERATIONS, self.generations // (2 * K)) if K > 1 else 0
        return S, max(1, self.generations - S * (K if K > 1 else 0))

    def ga_config(self, stages: bool = False) -> GAConfig:
        S, multi = self.schedule()
        return GAConfig(
            stages=stages,
            population=self.population,
            generations=multi,
            loop_generations=self.loop_generations,
            random_search=self.random_search,
            specialist_generations=S,
            screen_rollouts=int(POSTURE_SCREEN_SHARE * self.ga_budget),
        )

    def gene_spec(self) -> GeneSpec:
        return GeneSpec(tasks=self.tasks, n_steps=self.n_steps, evolve_contraction=self.contraction)

    def eval_config(self, seed: int) -> EvalConfig:
        return EvalConfig(self.tasks, worlds=draw_worlds(seed, self.worlds))

    @property
    def ga_budget(self) -> int:
        return self.budget if self.random_search else int(round(self.ga_share * self.budget))

    def refine_budget(self, ga_spent: int) -> int:
        """Rollouts the refinement may spend after a GA that spent `ga_spent`."""
        if self.random_search or self.refine_rounds <= 0:
            return 0
        return int(round(ga_spent * (1 - self.ga_share) / self.ga_share))

    def checked(self) -> dict:
        """What a resumed run must share with the checkpoint's (the GA checks its own)."""
        d = asdict(self)
        return {**{k: d[k] for k in ("budget", "worlds", "ga_share")}, "starts": list(self.starts)}

    @property
    def schemes(self) -> tuple[str, ...]:
        """The starts' specialist schemes: one start when there is no specialist phase (random
        search, one task, a run too short for one), where every scheme is the same run."""
        if self.random_search or len(self.tasks) < 2 or self.schedule()[0] == 0:
            return self.starts[:1]
        return self.starts


class Counting:
    """An evaluator that counts the task rollouts it is asked for (genes x tasks)."""

    def __init__(self, evaluate: Callable, n_tasks: int) -> None:
        self.evaluate, self.n_tasks, self.count = evaluate, n_tasks, 0

    def __call__(self, genes, seed, tasks=None):
        self.count += len(genes) * (self.n_tasks if tasks is None else len(tasks))
        return self.evaluate(genes, seed, tasks)

    def above(self, genes, seed, task, bar):
        """`refine.judge` on the evaluator, as (N, 1); each design counts as one rollout
        however cheaply it was judged, so that the budget (and with it the run) does not
        depend on the saving."""
        self.count += len(genes)
        return judge(self.evaluate, genes, seed, task, bar)[:, None]

    @property
    def cut(self) -> int:
        """Designs judged by the first world alone (`Evaluator.above`)."""
        return getattr(self.evaluate, "cut", 0)

    def many(self, requests):
        """Several requests at once (`Evaluator.many`), counted as they would be one by one."""
        for genes, _, tasks in requests:
            self.count += len(genes) * (self.n_tasks if tasks is None else len(tasks))
        many = getattr(self.evaluate, "many", None)
        return many(requests) if many else [self.evaluate(*r) for r in requests]


def pick_scales(truss: Truss, tasks: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    """Each task's objective resolution, `enough` value and floor on truss, for pick rules."""
    ts = [get_task(t) for t in tasks]
    return (
        np.array([t.resolution for t in ts]),
        np.array([t.enough for t in ts]),
        np.array([t.floor_for(truss) for t in ts]),
    )


def gene_channel_map(truss: Truss, gene: Gene):
    """The validated ChannelMap of one gene."""
    hg = half_graph(truss)
    con = None if gene.contraction is None else hg.expand_beams(gene.contraction, fill=1)
    return channel_map(truss, hg.expand(gene.half), con)


def design_files(
    truss: Truss,
    gene: Gene,
    tasks: tuple[str, ...],
    worlds: tuple[EpisodeDraw, ...] = (NOMINAL,),
):
    """ChannelMap and per-task Sequences of one gene; a task that stops plays until the stop
    that scores best over `worlds` (the search's, `codesign.rollouts.sequence_seconds`)."""
    cmap = gene_channel_map(truss, gene)
    seqs = {
        t: Sequence(
            gene.sequences[k],
            sequence_seconds(truss, cmap.channels, gene.sequences[k], t, worlds, cmap.contraction),
            truss.step_seconds,
        )
        for k, t in enumerate(tasks)
    }
    return cmap, seqs


@dataclass
class Stops:
    """When the search stops: a safety deadline (monotonic seconds) and whether it struck."""

    deadline: float = float("inf")
    struck: bool = False

    def timed_out(self) -> bool:
        if time.monotonic() > self.deadline:
            self.struck = True
        return self.struck


@dataclass
class Outcome:
    """What a search ended with: the chosen front member and the refinement's log."""

    chosen: int | None = None
    refinement: list[dict] = field(default_factory=list)
    stopped: str = ""  # "" = the budget ran out as planned; else what cut the run
    interrupted: BaseException | None = None  # Ctrl-C or a lost cluster, re-raised by the caller
    measures: dict | None = None  # the pick's nominal replay per task; None = nothing written


def refine_front(
    ga: GA, ev: Counting, cfg: SearchConfig, stops: Stops, echo: Callable[[str], None]
) -> tuple[int, list[dict]]:
    """Refine the GA's front within `cfg.refine_budget(ga.rollouts)` rollouts (module
    docstring); returns the pick's index in the archive and the refinement's records."""
    tasks = ga.spec.tasks
    scales = pick_scales(ga.truss, tasks)
    n_cand = cfg.refine_candidates
    ranked = pick_order(ga.archive.F, tasks, cfg.rule, *scales).tolist()
    firsts = [int(np.argmax(ga.archive.F[:, k])) for k in range(len(tasks))]
    order = list(dict.fromkeys(firsts + ranked))[:n_cand]
    floor = scales[2]
    pose = [k for k, t in enumerate(tasks) if get_task(t).pose]
    reached = (ga.archive.F >= floor).sum(axis=0)
    postures = tuple(sorted(pose, key=lambda k: (reached[k], k))) if cfg.screen_share > 0 else ()
    if postures:  # the rest of the front, nearest the scarcest posture first, may be screened
        by_posture = np.argsort(-ga.archive.F[:, postures[0]], kind="stable").tolist()
        order += [i for i in by_posture if i not in order]
    records: list[dict] = []
    start, cut = ev.count, ev.cut
    total = start + cfg.refine_budget(ga.rollouts)
    screen_end = start + cfg.screen_share * (total - start)

    def refine(i: int, n: int, until: float, label: str, how=refine_sequences, **kw) -> None:
        if "restarts" in kw:  # restarts are one batch per task: no more than half the share
            kw["restarts"] = int(
                min(kw["restarts"], max(2, (until - ev.count) // (2 * len(tasks))))
            )
        before = ga.archive.F[i].copy()
        gene, F, used, log = how(
            ga.archive.genes[i],
            before,
            tasks,
            ev,
            ga.seed + n,
            should_stop=lambda: ev.count >= until or stops.timed_out(),
            **kw,
        )
        ga.archive.genes[i], ga.archive.F[i] = gene, F
        ga.evaluations += used
        ga.best_ever = np.maximum(ga.best_ever, F)
        records.extend({"candidate": n + 1, **r} for r in log)
        pairs = "  ".join(
            f"{t} {show_objective(t, a)}->{show_objective(t, b)}"
            for t, a, b in zip(tasks, before, F, strict=True)
        )
        echo(f"{label} ({len(log)} rounds, {used} rollouts): {pairs}")

    screened = []  # triage: which candidates (and other front members) hold the postures
    for n, i in enumerate(order):
        if n >= n_cand and (not postures or ev.count >= screen_end):
            break
        if postures:
            refine(
                i,
                n,
                total,
                f"held states of candidate {n + 1}",
                how=screen_held,
                floor=floor,
                order=postures,
            )
        screened.append(i)
    holds = [n for n, i in enumerate(screened) if (ga.archive.F[i, pose] >= floor[pose]).all()]
    if postures and holds:
        names = ", ".join(str(n + 1) for n in holds)
        many = len(holds) > 1
        echo(
            f"candidate{'s' * many} {names} of {len(screened)} reach{'es' * (not many)} every "
            f"posture floor with a held state: only {'they are' if many else 'it is'} refined "
            "further"
        )
    else:
        if postures:
            echo(
                "no candidate reaches every posture floor with a held state: "
                f"the first {min(n_cand, len(screened))} are refined"
            )
        holds = list(range(min(n_cand, len(screened))))
    for m, n in enumerate(holds):
        until = ev.count + (total - ev.count) / (len(holds) - m)
        refine(
            order[n],
            n,
            until,
            f"refined candidate {n + 1}",
            rounds=cfg.refine_rounds,
            restarts=cfg.restarts,
            held=False,
            mirror_pairs=ga.truss.mirror_pairs,
        )
    ga.archive = front_of(ga.archive, len(ga.archive), ga.rng)  # drop what the refined beat
    cut = ev.cut - cut
    echo(
        f"refinement: {ev.count - start} rollouts, {cut} of them judged in the nominal world alone"
    )
    records.append({"refinement_rollouts": ev.count - start, "nominal_only": cut})
    return hand_over(ga, cfg), records


def hand_over(ga: GA, cfg: SearchConfig) -> int:
    """Index of the front member the search hands over: of those reaching the most task
    floors, the pick rule's first. The refinement's candidates follow the rule with every
    floor first (`pick_order`): there the order says where
    rollouts go; here the count says how many tasks the design does."""
    tasks = ga.spec.tasks
    return pick(ga.archive.F, tasks, cfg.rule, *pick_scales(ga.truss, tasks), most_floors=True)


def history_lines(path: Path, upto: int) -> list[str]:
    """The history records (JSON lines) of generations 1..upto."""
    if not path.exists():
        return []
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    return [ln for ln in lines if json.loads(ln)["generation"] <= upto]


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
    return (
        f"warning: every design of generation {generation} fell in every task; the settle "
        f"test of {path}: {verdict}; `truss-codesign check {path}` says what is wrong "
        "with the truss"
    )


def generation_line(h: dict, cap: int | None, dt: float) -> str:
    """One progress line of a generation's history record (`cap`: the generations cap)."""
    best = "  ".join(
        f"{t} {show_objective(t, v)}" for t, v in h["best_ever"].items() if v is not None
    )
    phase = "" if h.get("phase", "multi-task") == "multi-task" else f" [{h['phase']}]"
    gen = f"{h['generation']:4d}" + ("" if cap is None else f"/{cap}")
    return (
        f"gen {gen}{phase}  rollouts {h['rollouts']:5d}/{h['budget']}  "
        f"best: {best}  front {h['front']}  {dt:.1f} s"
    )


def run_ga(
    ga: GA,
    cfg: SearchConfig,
    out: Path,
    stops: Stops,
    echo: Callable[[str], None],
    on_generation: Callable[[dict], None] = lambda h: None,
) -> str:
    """Run the GA's generations within its share of the budget, appending to
    out/history.jsonl and checkpointing every generation; returns "" when its share or its
    generations are done, "max-minutes" when the safety stop cut it. A share spent before the
    specialist phase ends closes the phase (`GA.end_specialists_early`), as the safety stop
    does, so a small budget stays small. KeyboardInterrupt propagates (the last checkpoint is
    intact)."""
    hist, ckpt = out / "history.jsonl", out / "checkpoint.json"
    cap = None if cfg.generations is None else ga.total_generations
    while ga.generation < ga.total_generations:
        if ga.rollouts >= cfg.ga_budget:
            if not len(ga.archive):  # the share ran out before the first front: close the phase
                n = ga.end_specialists_early()
                echo(
                    f"the GA's share ran out in the specialist phase: its {n} best designs "
                    "so far, simulated on every task, are the front"
                )
            return ""
        if stops.timed_out():
            return "max-minutes"
        g0 = time.monotonic()
        h = ga.step()
        h["budget"] = cfg.ga_budget
        with hist.open("a") as f:
            f.write(json.dumps(h) + "\n")
        atomic_write_json(ckpt, {**ga.state(), "search": cfg.checked()}, indent=None)
        echo(generation_line(h, cap, time.monotonic() - g0))
        on_generation(h)
    return ""


def load_checkpoint(ga: GA, cfg: SearchConfig, out: Path) -> None:
    """Continue the run saved in out: the GA's state, its history cut to its generation."""
    ckpt = out / "checkpoint.json"
    d = read_json(ckpt)
    if d.get("search", cfg.checked()) != cfg.checked():
        raise FileFormatError(
            f"{ckpt}: made with other search settings {d['search']}; rerun "
            "without --resume or match them"
        )
    ga.load_state(d)
    hist = out / "history.jsonl"
    kept = history_lines(hist, ga.generation)
    hist.write_text("".join(ln + "\n" for ln in kept))


def write_results(
    out: Path,
    truss: Truss,
    ga: GA,
    cfg: SearchConfig,
    rrd: bool = True,
    chosen_index: int | None = None,
    refinement: list[dict] | None = None,
    extra: dict | None = None,
) -> dict:
    """Write channels and sequences of the chosen front member (by the pick rule unless
    given), pareto.json and evolve.rrd. Returns the chosen design's nominal float64 replay
    measures per task."""
    tasks = ga.spec.tasks
    front = ga.archive
    i = hand_over(ga, cfg) if chosen_index is None else chosen_index
    chosen = front.genes[i]
    cmap, seqs = design_files(truss, chosen, tasks, cfg.eval_config(ga.seed).worlds)
    save_channels(out / "channels.json", truss, cmap)
    save_sequences(out / "sequences.json", truss, cmap, seqs)
    members = []
    for g, f in zip(front.genes, front.F, strict=True):
        cm = gene_channel_map(truss, g)
        members.append(
            {
                "objectives": dict(zip(tasks, f.tolist(), strict=True)),
                "channels": cm.channels.tolist(),
                "contraction": None if cm.contraction is None else cm.contraction.tolist(),
                "sequences": {
                    t: np.asarray(g.sequences[k]).astype(int).tolist() for k, t in enumerate(tasks)
                },
            }
        )
    measures, trajs = {}, {}
    for t in tasks:
        trajs[t], measures[t] = replay(
            truss,
            cmap.channels,
            seqs[t].pattern,
            t,
            seconds=seqs[t].seconds,
            contraction=cmap.contraction,
        )
    atomic_write_json(
        out / "pareto.json",
        {
            "format": PARETO_FORMAT,
            "truss_hash": truss.hash,
            "tasks": list(tasks),
            "units": {t: get_task(t).units for t in tasks},
            "objectives": f"worst over the nominal world and {cfg.worlds} perturbed ones",
            "budget": cfg.budget,
            "generations": ga.generation,
            "evaluations": ga.evaluations,
            "rollouts": rollouts_spent(ga, refinement),
            "pick_rule": cfg.rule,
            "chosen": i,
            "chosen_replay": measures,
            "refinement": refinement or [],
            "members": members,
            **(extra or {}),
        },
    )
    if rrd:
        write_rrd(out / "evolve.rrd", truss, out / "history.jsonl", cmap, trajs)
    return measures


def write_rrd(path: Path, truss: Truss, history: Path, cmap, trajs: dict) -> None:
    """Objective curves per generation and the chosen design performing each task."""
    import rerun as rr

    rec = rr.RecordingStream("truss-evolve")
    rec.save(str(path))
    for ln in history_lines(history, 10**9):
        h = json.loads(ln)
        rec.set_time("generation", sequence=h["generation"])
        for t, s in h["objectives"].items():
            rec.log(f"objectives/{t}/best", rr.Scalars(s["best"]))
            rec.log(f"objectives/{t}/median", rr.Scalars(s["median"]))
    try:
        from sim.rerun_truss import log_ground, log_trajectory
    except ImportError:
        log_trajectory = None
    if log_trajectory is not None:
        rec.reset_time()  # replays live on their own sim_time timeline, not at a generation
        log_ground(rec)
        for t, traj in trajs.items():
            log_trajectory(rec, truss, traj, cmap.channels, entity=f"replay/{t}")
    rec.flush()


def format_measures(task: str, m: dict[str, float]) -> str:
    """One line of a task's physical measures."""
    keys = [
        "objective",
        "forward_m",
        "heading_deg",
        "max_abs_heading_deg",
        "tilt_deg",
        "max_tilt_deg",
        "drop_m",
        "held_drop_m",
        "drop_frac",
        "clearance_m",
    ]
    extra = [k for k in m if k.endswith("_error_deg") or k == "forward_m_per_min"]
    parts = [f"{k}={m[k]:.3f}" for k in keys + extra if k in m]
    if "objective" in m and fell(task, m["objective"]):
        parts[0] = "objective=fell"  # the fall penalty is no score
    parts.append("FALLEN" if m.get("fallen") else "standing")
    return " ".join(parts)


def run_exists(out: Path) -> bool:
    """Whether `out` holds a search's checkpoint (of one start, or of the first of several)."""
    return (out / "checkpoint.json").exists() or (out / "start1" / "checkpoint.json").exists()


def goals_met(truss: Truss, cfg: SearchConfig, seed: int, gene: Gene) -> tuple[int, int]:
    """How many tasks' goals a design meets in every world of the run (the nominal one and
    the perturbed ones) and in the nominal one, replayed in float64 as the search scored it."""
    worlds = cfg.eval_config(seed).worlds  # the nominal one first
    cmap, seqs = design_files(truss, gene, cfg.tasks, worlds)
    played = played_in(truss, cmap, seqs, worlds[1:])
    every = sum(h.nominal_met and h.met == h.worlds for h in played)
    return every, sum(h.nominal_met for h in played)


def run_search(
    truss: Truss,
    truss_path: str,
    cfg: SearchConfig,
    seed: int,
    evaluate: Callable,
    out: Path,
    resume: bool = False,
    rrd: bool = True,
    echo: Callable[[str], None] = print,
    warn: Callable[[str], None] = print,
    interrupts: tuple[type[BaseException], ...] = (),
) -> tuple[GA, Outcome]:
    """The whole search into `out`: every start (`SearchConfig.starts`), then the hand-over
    and the result files, and out/truss.json (the folder is self-contained: later commands
    find the truss there). One start writes into `out` itself; several each write a whole run
    into out/startN (checkpoint, history, pareto, design), one after the other, and the start
    whose pick meets the most goals in every world of the run, then in the nominal one (the
    first on a tie), is written into `out` as well, its pareto.json listing every start.
    Ctrl-C (and `interrupts`, a lost cluster) stop a start with the last generation's
    checkpoint intact and its pick written, no refinement, and no later start runs; the
    exception is in the outcome for the caller to report, and `resume` continues there."""
    schemes = cfg.schemes
    if len(schemes) == 1:
        return _run_start(
            truss,
            truss_path,
            cfg,
            seed,
            evaluate,
            out,
            resume,
            rrd,
            echo,
            warn,
            interrupts,
            schemes[0],
        )
    runs, last = [], None
    for n, scheme in enumerate(schemes, 1):
        sub = out / f"start{n}"
        sub.mkdir(parents=True, exist_ok=True)
        echo(f"start {n} of {len(schemes)}: specialists {scheme}")
        again = resume and (sub / "checkpoint.json").exists()
        ga, outcome = _run_start(
            truss,
            truss_path,
            cfg,
            seed,
            evaluate,
            sub,
            again,
            False,
            echo,
            warn,
            interrupts,
            scheme,
        )
        last = (ga, outcome)
        if outcome.measures is not None:
            gene = ga.archive.genes[
                hand_over(ga, cfg) if outcome.chosen is None else outcome.chosen
            ]
            runs.append((n, scheme, ga, outcome, goals_met(truss, cfg, seed, gene)))
        if outcome.interrupted is not None or outcome.stopped:
            break
    if not runs:
        return last
    best = max(runs, key=lambda r: (*r[4], -r[0]))
    n, scheme, ga, outcome, _ = best
    for r in runs:
        echo(
            f"start {r[0]} (specialists {r[1]}): its pick meets {r[4][0]} goals in every "
            f"world of the run, {r[4][1]} in the nominal one"
            + ("  <- handed over" if r is best else "")
        )
    starts = [
        {
            "start": r[0],
            "specialists": r[1],
            "folder": f"start{r[0]}",
            "rollouts": rollouts_spent(r[2], r[3].refinement),
            "goals_met_every_world": r[4][0],
            "goals_met_nominal": r[4][1],
        }
        for r in runs
    ]
    save_design_truss(out, truss)
    atomic_write_bytes(out / "history.jsonl", (out / f"start{n}" / "history.jsonl").read_bytes())
    measures = write_results(
        out,
        truss,
        ga,
        cfg,
        rrd,
        outcome.chosen,
        outcome.refinement,
        {
            "rollouts": sum(r["rollouts"] for r in starts),  # the whole search's work
            "chosen_start": n,
            "starts": starts,
        },
    )
    ga_last, out_last = last
    cut = Outcome(
        chosen=outcome.chosen,
        refinement=outcome.refinement,
        stopped=out_last.stopped,
        interrupted=out_last.interrupted,
        measures=measures,
    )
    return (ga_last if out_last.interrupted is not None else ga), cut


def rollouts_spent(ga: GA, refinement: list[dict] | None) -> int:
    """Task rollouts one start spent: its GA's and its refinement's."""
    return ga.rollouts + sum(r.get("refinement_rollouts", 0) for r in refinement or [])


def _run_start(
    truss: Truss,
    truss_path: str,
    cfg: SearchConfig,
    seed: int,
    evaluate: Callable,
    out: Path,
    resume: bool,
    rrd: bool,
    echo: Callable[[str], None],
    warn: Callable[[str], None],
    interrupts: tuple[type[BaseException], ...],
    scheme: str,
) -> tuple[GA, Outcome]:
    """One start into `out`: GA, refinement, pick and the result files (`run_search`)."""
    ev = Counting(evaluate, len(cfg.tasks))
    ga = GA(truss, cfg.gene_spec(), cfg.ga_config(stages=scheme == "stages"), seed, ev)
    ckpt, hist = out / "checkpoint.json", out / "history.jsonl"
    if resume:
        load_checkpoint(ga, cfg, out)
        echo(f"resuming at generation {ga.generation} ({ga.rollouts} rollouts)")
    else:
        hist.write_text("")
    save_design_truss(out, truss)  # after the checkpoint's check: a refused resume keeps it
    stops = Stops(time.monotonic() + cfg.max_minutes * 60 if cfg.max_minutes > 0 else np.inf)
    outcome = Outcome()
    warned = []

    def check_falls(h: dict) -> None:
        if not warned and all_fell(h):
            warned.append(True)
            warn(fall_warning(truss, truss_path, h["generation"]))

    try:
        outcome.stopped = run_ga(ga, cfg, out, stops, echo, check_falls)
    except (KeyboardInterrupt, *interrupts) as e:
        outcome.interrupted = e
        if ckpt.exists():  # drop the half-done generation
            ga.load_state(read_json(ckpt))
        else:
            ga.archive = ga.archive.take(np.zeros(0, dtype=np.int64))
    if outcome.stopped == "max-minutes" and not len(ga.archive):
        n = ga.end_specialists_early()
        if n:
            echo(
                f"cut in the specialist phase: its {n} best designs so far, simulated on "
                "every task, are the front"
            )
    if not len(ga.archive):
        return ga, outcome
    if outcome.interrupted is None and not outcome.stopped and cfg.refine_budget(ga.rollouts):
        snapshot = (list(ga.archive.genes), ga.archive.F.copy(), ga.evaluations)
        try:
            outcome.chosen, outcome.refinement = refine_front(ga, ev, cfg, stops, echo)
            if stops.struck:
                outcome.stopped = "max-minutes"
        except (KeyboardInterrupt, *interrupts) as e:
            outcome.interrupted = e
            ga.archive.genes, ga.archive.F, ga.evaluations = snapshot
            warn("refinement interrupted; writing the GA's pick")
    outcome.measures = write_results(out, truss, ga, cfg, rrd, outcome.chosen, outcome.refinement)
    return ga, outcome
