"""The search around the GA (`codesign.search`): the budget in rollouts, robust objectives
over perturbed worlds, the refinement's triage and the pick."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from codesign.ga import GA, GAConfig, Pool, pick
from codesign.gene import Gene, GeneSpec, random_gene
from codesign.half_graph import half_graph
from codesign.rollouts import EvalConfig, Evaluator, evaluate_batch
from codesign.search import (
    Counting,
    SearchConfig,
    Stops,
    hand_over,
    pick_scales,
    refine_front,
    run_search,
)
from codesign.tasks import TASKS, get_task, register_task, turn_task
from codesign.worlds import NOMINAL, draw_worlds
from sim.truss import load_truss

SMALL_PATH = "examples/small.json"
SMALL = load_truss(SMALL_PATH)
TASK_NAMES = ("_se_forward", "_se_turn")


@pytest.fixture(scope="module", autouse=True)
def short_tasks():
    """Short versions of the table's walking tasks, so a run takes seconds."""
    fwd = get_task("forward")
    register_task(type(fwd)(**{**fwd.__dict__, "name": "_se_forward", "seconds": 3.0}))
    register_task(turn_task(90.0, name="_se_turn", seconds=3.0))
    yield
    for n in TASK_NAMES:
        TASKS.pop(n, None)


def _distinct_layouts(ga: GA, n: int) -> list[Gene]:
    genes, seen = [], set()
    while len(genes) < n:  # n layouts, no two alike
        g = ga.random_genes(1)[0]
        if g.half.tobytes() not in seen:
            seen.add(g.half.tobytes())
            genes.append(g)
    return genes


def _refine(ga: GA, fake, candidates: int):
    """The refinement with a budget that never runs out (the GA 'spent' a lot)."""
    ga.rollouts = 10**9
    cfg = SearchConfig(tasks=ga.spec.tasks, refine_rounds=3, refine_candidates=candidates)
    return refine_front(ga, Counting(fake, len(ga.spec.tasks)), cfg, Stops(), lambda s: None)


def test_the_hand_over_is_the_member_doing_the_most_tasks() -> None:
    """With no member at every floor, the rule's first would be a design just short of both
    floors; the search hands over the one that does a task."""
    spec = GeneSpec(tasks=("forward", "lower"), n_steps=2)
    ga = GA(SMALL, spec, GAConfig(), 0, lambda *a: None)
    f0, l0 = (get_task(t).floor_for(SMALL) for t in spec.tasks)
    F = np.array([[f0 - 0.05, l0 - 0.05], [f0 + 0.5, -1.0], [-1.0, l0 - 0.1]])
    ga.archive = Pool(_distinct_layouts(ga, 3), F)
    cfg = SearchConfig(tasks=spec.tasks)
    assert pick(F, spec.tasks, cfg.rule, *pick_scales(SMALL, spec.tasks)) == 0
    assert hand_over(ga, cfg) == 1


def test_only_candidates_that_hold_the_postures_are_refined_further() -> None:
    from collections import Counter

    spec = GeneSpec(tasks=("forward", "lower"), n_steps=2)
    ga = GA(SMALL, spec, GAConfig(), 0, lambda *a: None)
    genes = _distinct_layouts(ga, 6)
    holders = {genes[1].half.tobytes(), genes[4].half.tobytes()}  # only they can lower
    calls: Counter = Counter()

    def fake(gs, seed, tasks):  # forward: bits set; lower: 1 m when held on a holder layout
        out = []
        for g in gs:
            calls[g.half.tobytes(), tasks[0]] += 1
            seq = g.sequences[0]
            if tasks[0] == "forward":
                out.append(float(seq.sum()))
            else:
                out.append(float((seq == seq[0]).all() and g.half.tobytes() in holders))
        return np.array(out, dtype=np.float64)[:, None]

    for g in genes:  # none lowers with the sequence it came with
        g.sequences[1] = False
        g.sequences[1][0, 0] = True
    F = np.array(
        [
            [
                fake([Gene(g.half, g.sequences[k : k + 1])], None, (t,))[0, 0]
                for k, t in enumerate(spec.tasks)
            ]
            for g in genes
        ]
    )
    assert (F[:, 1] == 0).all() and get_task("lower").floor_for(SMALL) < 1.0
    ga.archive = Pool(genes, F)
    before, used = dict(calls), ga.evaluations
    chosen, log = _refine(ga, fake, candidates=6)
    n_held = 2**SMALL.n_channels
    for g in genes:
        key = g.half.tobytes()
        new_calls = {t: calls[key, t] - before.get((key, t), 0) for t in spec.tasks}
        if key in holders:  # held states, then restarts and climbing
            assert new_calls["forward"] >= SearchConfig().restarts
        else:  # the held states alone
            assert new_calls == {"forward": 0, "lower": n_held}
    assert ga.archive.genes[chosen].half.tobytes() in holders
    assert ga.archive.F[chosen, 1] == 1.0
    assert [r["candidate"] for r in log if "held_state" in r] == list(range(1, 7))
    assert ga.evaluations - used == sum(calls.values()) - sum(before.values())


def test_the_triage_screens_the_rest_of_the_front_scarcest_posture_first() -> None:
    from collections import Counter

    spec = GeneSpec(tasks=("forward", "lower", "tilt"), n_steps=2)
    ga = GA(SMALL, spec, GAConfig(), 0, lambda *a: None)
    genes = _distinct_layouts(ga, 8)
    floor = get_task("lower").floor_for(SMALL)
    own = {g.half.tobytes(): floor * j / 10 for j, g in enumerate(genes)}  # all short of it
    holders = {genes[2].half.tobytes(), genes[6].half.tobytes()}
    calls: Counter = Counter()

    def fake(gs, seed, tasks):  # lowering held on a holder: 1 m; tilt always within 1 deg
        out = []
        for g in gs:
            key, seq = g.half.tobytes(), g.sequences[0]
            calls[key, tasks[0]] += 1
            held = bool((seq == seq[0]).all())
            out.append(
                {
                    "forward": float(seq.sum()),
                    "tilt": -1.0,
                    "lower": 1.0 if held and key in holders else own[key],
                }[tasks[0]]
            )
        return np.array(out, dtype=np.float64)[:, None]

    F = np.array(
        [
            [float(g.half.tobytes() == genes[0].half.tobytes()), own[g.half.tobytes()], -1.0]
            for g in genes
        ]
    )
    ga.archive = Pool(genes, F)
    chosen, log = _refine(ga, fake, candidates=2)  # two candidates
    n_held = 2**SMALL.n_channels
    screened = [r["candidate"] for r in log if "held_state" in r and r["held_state"] == "lower"]
    assert len(screened) == 8  # no time limit: the whole front
    for g in genes:
        key = g.half.tobytes()
        if key not in holders:  # lowering is the scarce posture: tilt is never tried
            assert (calls[key, "lower"], calls[key, "tilt"], calls[key, "forward"]) == (
                n_held,
                0,
                0,
            )
        else:
            assert calls[key, "tilt"] >= n_held and calls[key, "forward"] >= SearchConfig().restarts
    assert ga.archive.genes[chosen].half.tobytes() in holders and ga.archive.F[chosen, 1] == 1.0


def _search(
    out: Path, workers: int, budget: int = 400, resume: bool = False, echo=None, **kw
) -> tuple[GA, object]:
    cfg = SearchConfig(
        tasks=TASK_NAMES,
        population=6,
        loop_generations=2,
        n_steps=2,
        budget=budget,
        worlds=2,
        refine_rounds=2,
        refine_candidates=1,
        **{"specialist_generations": 1, **kw},
    )
    out.mkdir(parents=True, exist_ok=True)
    with Evaluator(SMALL, cfg.eval_config(3), workers=workers) as ev:
        return run_search(
            SMALL, SMALL_PATH, cfg, 3, ev, out, resume, rrd=False, echo=echo or (lambda s: None)
        )


def test_the_budget_gives_the_same_run_with_one_or_two_workers(tmp_path: Path) -> None:
    ga1, o1 = _search(tmp_path / "one", workers=1)
    ga2, o2 = _search(tmp_path / "two", workers=2)
    h1 = (tmp_path / "one" / "history.jsonl").read_text()
    assert h1 == (tmp_path / "two" / "history.jsonl").read_text() and h1
    p1, p2 = (json.loads((tmp_path / d / "pareto.json").read_text()) for d in ("one", "two"))
    assert p1["members"] == p2["members"] and p1["chosen"] == p2["chosen"]
    assert p1["refinement"] == p2["refinement"]
    assert not o1.stopped and o1.measures is not None
    # The GA stops at the first generation end past its share (0.6 x 400 rollouts).
    hist = [json.loads(ln) for ln in h1.splitlines()]
    assert hist[-1]["rollouts"] >= 240 > hist[-2]["rollouts"]


def _read(folder: Path, name: str):
    return json.loads((folder / name).read_text())


def test_two_starts_hand_over_the_one_whose_pick_meets_more_goals(tmp_path: Path) -> None:
    """The default: a start with the specialists apart and one with the stages, each a whole
    run in its folder; `out` holds the handed-over one, its pareto.json listing both."""
    ga, outcome = _search(tmp_path / "two", workers=1)
    out = tmp_path / "two"
    p = _read(out, "pareto.json")
    starts = p["starts"]
    assert [s["specialists"] for s in starts] == ["apart", "stages"]
    key = [(s["goals_met_every_world"], s["goals_met_nominal"], -s["start"]) for s in starts]
    assert p["chosen_start"] == starts[max(range(2), key=key.__getitem__)]["start"]
    chosen = out / f"start{p['chosen_start']}"
    for name in ("channels.json", "sequences.json", "history.jsonl"):
        assert (out / name).read_text() == (chosen / name).read_text(), name
    assert p["members"] == _read(chosen, "pareto.json")["members"]
    assert p["rollouts"] == sum(s["rollouts"] for s in starts)
    assert outcome.measures == p["chosen_replay"]
    met = [
        bool(get_task(t).met({k: np.array([v]) for k, v in m.items()})[0])
        for t, m in p["chosen_replay"].items()
    ]
    assert starts[p["chosen_start"] - 1]["goals_met_nominal"] == sum(met)
    assert _read(out / "start1", "checkpoint.json")["config"]["stages"] is False
    assert _read(out / "start2", "checkpoint.json")["config"]["stages"] is True
    # Each start is the run of its scheme alone, and a resumed search gives the same.
    _search(tmp_path / "stages", workers=1, starts=("stages",))
    assert (
        _read(tmp_path / "stages", "pareto.json")["members"]
        == _read(out / "start2", "pareto.json")["members"]
    )
    _search(out, workers=1, resume=True)
    assert _read(out, "pareto.json")["members"] == p["members"]


def test_a_bigger_budget_runs_longer_and_a_generation_cap_stops_it(tmp_path: Path) -> None:
    small, _ = _search(tmp_path / "a", workers=1, budget=200)
    big, _ = _search(tmp_path / "b", workers=1, budget=800)
    assert big.generation > small.generation and big.rollouts > small.rollouts
    capped, _ = _search(tmp_path / "c", workers=1, budget=10**6, generations=4)
    assert capped.generation == 4  # 2 specialist generations (1 per task), 2 multi-task


def test_a_small_budget_keeps_the_specialists_within_it(tmp_path: Path) -> None:
    """The GA's share of 100 rollouts is 60: 5 specialist generations per task (2 tasks, 3
    children each) fit in half of it, where the full 16 would spend 96."""
    ga, outcome = _search(tmp_path / "small", workers=1, budget=100, specialist_generations=None)
    assert ga.specialist_total == 10 and outcome.measures is not None
    hist = [
        json.loads(ln) for ln in (tmp_path / "small" / "history.jsonl").read_text().splitlines()
    ]
    assert hist[-1]["rollouts"] < 60 + 6 * 3  # its share, at most one generation past it


def test_a_budget_spent_in_the_specialist_phase_ends_the_ga_there(tmp_path: Path) -> None:
    """20 specialist generations per task cost more than the GA's share of 100 rollouts (60):
    the GA stops at the first generation end past it, its specialists so far form the front,
    and the refinement gets its share of what the GA spent, so the run stays near 100."""
    lines: list[str] = []
    cfg_kw = {"budget": 100, "specialist_generations": 20, "starts": ("apart",)}
    ga, outcome = _search(tmp_path / "s", workers=1, echo=lines.append, **cfg_kw)
    hist = [json.loads(ln) for ln in (tmp_path / "s" / "history.jsonl").read_text().splitlines()]
    assert all(h["phase"].startswith("specialist") for h in hist)
    assert hist[-1]["rollouts"] >= 60 > hist[-2]["rollouts"]
    assert any("share ran out in the specialist phase" in ln for ln in lines)
    assert not outcome.stopped and outcome.measures is not None and len(ga.archive) >= 1
    pareto = json.loads((tmp_path / "s" / "pareto.json").read_text())
    assert pareto["rollouts"] <= 1.1 * 100  # the budget, give or take the generation past it


def test_a_safety_stop_in_the_specialist_phase_still_writes_a_design(
    tmp_path: Path, monkeypatch
) -> None:
    """--max-minutes striking in the second task's specialist phase: the specialists so far
    are simulated on every task and the pick among them is written, marked as cut."""
    checks = {"n": 0}

    def strikes_at_the_fourth_check(self) -> bool:  # after 3 specialist generations
        checks["n"] += 1
        self.struck = self.struck or checks["n"] >= 4
        return self.struck

    monkeypatch.setattr(Stops, "timed_out", strikes_at_the_fourth_check)
    ga, outcome = _search(tmp_path / "cut", workers=1, budget=10**6, specialist_generations=2)
    assert ga.generation == 3 and ga.in_specialists  # forward's 2, then 1 of turn's
    assert outcome.stopped == "max-minutes" and outcome.measures is not None
    assert len(ga.archive) >= 1 and not np.isnan(ga.archive.F).any()
    pareto = json.loads((tmp_path / "cut" / "pareto.json").read_text())
    chosen = pareto["members"][pareto["chosen"]]["objectives"]
    assert set(chosen) == set(TASK_NAMES)
    assert (tmp_path / "cut" / "channels.json").exists()


def test_the_refinement_spends_its_share_of_what_the_ga_spent() -> None:
    cfg = SearchConfig(ga_share=0.6)
    assert cfg.refine_budget(600) == 400
    assert SearchConfig(refine_rounds=0).refine_budget(600) == 0
    assert SearchConfig(random_search=True).refine_budget(600) == 0
    assert SearchConfig(random_search=True, budget=900).ga_budget == 900
    # A short run is mostly multi-task: --generations 2 on four tasks has no specialists.
    assert SearchConfig(generations=2).schedule() == (0, 2)
    assert SearchConfig(generations=128).schedule() == (16, 64)
    assert SearchConfig().schedule()[0] == 16
    # A small budget is a small run: the specialists take at most half the GA's share (of
    # 1 000 rollouts the GA's is 600; half pays for 2 generations x 4 tasks x 32 children).
    assert SearchConfig(budget=1000).schedule()[0] == 2
    assert SearchConfig(budget=100).schedule()[0] == 0
    # ... and a posture task's held-state screen at most a quarter of the GA's share: the
    # default's 1 200 pay for 16 layouts x 64 held states, 1 000 rollouts' 150 for two.
    assert SearchConfig().ga_config().screen_rollouts == 1200
    assert SearchConfig(budget=1000).ga_config().screen_rollouts == 150


def test_settings_out_of_range_are_refused_by_name() -> None:
    for kw, name in (
        ({"population": 3}, "population"),
        ({"budget": 0}, "budget"),
        ({"worlds": -1}, "worlds"),
        ({"rule": "best:fly"}, "fly"),
        ({"starts": ("apart", "fly")}, "starts: 'apart,fly'"),
        ({"starts": ("stages", "stages")}, "starts"),
        ({"starts": ()}, "starts"),
    ):
        with pytest.raises(ValueError, match=name):
            SearchConfig(**kw).validate()


def test_worlds_are_fixed_by_the_seed_and_start_with_the_nominal_one() -> None:
    a, b = draw_worlds(5, 4), draw_worlds(5, 4)
    assert a == b and a[0] == NOMINAL and len(a) == 5
    assert draw_worlds(6, 4) != a
    assert all(0.7 <= w.friction <= 1.3 and 0.8 <= w.speed <= 1.2 for w in a[1:])


def test_robust_objectives_are_the_worst_world_and_a_fall_anywhere_is_a_fall() -> None:
    rng = np.random.default_rng(1)
    spec = GeneSpec(tasks=TASK_NAMES, n_steps=2)
    genes = [random_gene(half_graph(SMALL), spec, rng) for _ in range(12)]
    worlds = draw_worlds(2, 3)
    robust = evaluate_batch(SMALL, genes, EvalConfig(TASK_NAMES, worlds=worlds))
    each = np.stack(
        [evaluate_batch(SMALL, genes, EvalConfig(TASK_NAMES, worlds=(w,))) for w in worlds]
    )
    assert np.array_equal(each[0], evaluate_batch(SMALL, genes, EvalConfig(TASK_NAMES)))
    for k, t in enumerate(TASK_NAMES):
        pen = -get_task(t).fall_penalty
        fell_any = (each[:, :, k] == pen).any(axis=0)
        honest = np.where(each[:, :, k] == pen, np.inf, each[:, :, k]).min(axis=0)
        np.testing.assert_array_equal(robust[:, k], np.where(fell_any, pen, honest))
    assert (each[1:] != each[:1]).any()  # the perturbed worlds do change the outcome


@pytest.mark.parametrize("task", ["forward", "turn_left"])
def test_designs_that_touch_the_ground_stop_early_and_score_as_before(task: str) -> None:
    """The search's rollouts stop a design, in all its worlds, once a non-leg joint of it
    touched the ground in one (`simulate_task(stop_fallen=True)`): its objective is the fall
    penalty either way, and every other design's is the same bit for bit."""
    from codesign.rollouts import design_arrays, simulate_task, worst_over_worlds

    table = load_truss("examples/table.json")
    rng = np.random.default_rng(0)
    spec = GeneSpec(tasks=(task,))
    genes = [random_gene(half_graph(table), spec, rng) for _ in range(12)]
    channels, _ = design_arrays(table, genes)
    patterns = np.stack([g.sequences[0] for g in genes])
    worlds, t = draw_worlds(1, 2), get_task(task)
    got = {}
    for stop in (False, True):
        traj = simulate_task(
            table,
            channels,
            patterns,
            t.seconds,
            record_every_s=0.25,
            worlds=worlds,
            stop_fallen=stop,
        )
        got[stop] = (worst_over_worlds(t, table, traj, len(worlds)), traj)
    np.testing.assert_array_equal(got[True][0], got[False][0])
    frozen = (got[True][1].positions[-1] == got[True][1].positions[-2]).all(axis=(1, 2))
    assert frozen.any() and (got[True][0].repeat(len(worlds))[frozen] == -t.fall_penalty).all()


def test_a_design_that_cannot_beat_the_bar_is_judged_by_the_nominal_world_alone() -> None:
    """`Evaluator.above`: the objectives of the designs that beat the bar, a bound at most the
    bar for the others, which ran in the nominal world alone when it showed they cannot."""
    rng = np.random.default_rng(1)
    spec = GeneSpec(tasks=TASK_NAMES, n_steps=2)
    genes = [random_gene(half_graph(SMALL), spec, rng) for _ in range(12)]
    worlds, seed = draw_worlds(2, 3), np.random.SeedSequence(0)
    nominal = evaluate_batch(SMALL, genes, EvalConfig(TASK_NAMES))
    cut = 0
    with Evaluator(SMALL, EvalConfig(TASK_NAMES, worlds=worlds)) as ev:
        for k, t in enumerate(TASK_NAMES):
            one = [Gene(g.half, g.sequences[k : k + 1], g.contraction) for g in genes]
            full = ev(one, seed, (t,))[:, 0]
            bar = float(np.median(full))
            got = ev.above(one, seed, t, bar)[:, 0]
            beats = full > bar
            assert beats.any() and not beats.all()
            np.testing.assert_array_equal(got[beats], full[beats])
            assert (got[~beats] <= bar).all()
            cut += int((np.maximum(nominal[:, k], -get_task(t).fall_penalty) <= bar).sum())
        assert ev.cut == cut > 0


def test_resume_after_the_budget_ran_out_changes_nothing(tmp_path: Path) -> None:
    ga, _ = _search(tmp_path / "r", workers=1)
    before = (tmp_path / "r" / "pareto.json").read_text()
    cfg = SearchConfig(
        tasks=TASK_NAMES,
        population=6,
        loop_generations=2,
        n_steps=2,
        budget=400,
        worlds=2,
        refine_rounds=2,
        refine_candidates=1,
        specialist_generations=1,
    )
    with Evaluator(SMALL, cfg.eval_config(3), workers=1) as ev:
        again, _ = run_search(
            SMALL,
            SMALL_PATH,
            cfg,
            3,
            ev,
            tmp_path / "r",
            resume=True,
            rrd=False,
            echo=lambda s: None,
        )
    assert again.generation == ga.generation
    assert json.loads((tmp_path / "r" / "pareto.json").read_text()) == json.loads(before)
    other = SearchConfig(**{**cfg.__dict__, "worlds": 3})
    with (
        pytest.raises(ValueError, match="other search settings"),
        Evaluator(SMALL, other.eval_config(3)) as ev,
    ):
        run_search(
            SMALL,
            SMALL_PATH,
            other,
            3,
            ev,
            tmp_path / "r",
            resume=True,
            rrd=False,
            echo=lambda s: None,
        )


def test_the_nominal_replay_equals_what_the_search_saw_in_the_nominal_world() -> None:
    from codesign.rollouts import replay
    from codesign.search import design_files

    rng = np.random.default_rng(4)
    spec = GeneSpec(tasks=TASK_NAMES, n_steps=2)
    genes = [random_gene(half_graph(SMALL), spec, rng) for _ in range(3)]
    nominal = evaluate_batch(SMALL, genes, EvalConfig(TASK_NAMES))  # float64, as the search
    for g, f in zip(genes, nominal, strict=True):
        cmap, seqs = design_files(SMALL, g, TASK_NAMES)
        for k, t in enumerate(TASK_NAMES):
            s = seqs[t]
            assert replay(SMALL, cmap.channels, s.pattern, t, s.seconds)[1]["objective"] == f[k]


def test_a_saved_turn_plays_until_the_stop_the_search_scored() -> None:
    from codesign.rollouts import replay
    from codesign.search import design_files

    # a turn of one degree in three rows (3 s each): random gaits of the small truss turn
    # further by the end
    register_task(turn_task(1.0, name="_se_nudge", seconds=9.0))
    try:
        tasks = ("_se_forward", "_se_nudge")
        rng = np.random.default_rng(5)
        spec = GeneSpec(tasks=tasks, n_steps=2)
        genes = [random_gene(half_graph(SMALL), spec, rng) for _ in range(8)]
        worlds = draw_worlds(3, 2)
        robust = evaluate_batch(SMALL, genes, EvalConfig(tasks, worlds=worlds))
        stopped = 0
        for g, f in zip(genes, robust, strict=True):
            cmap, seqs = design_files(SMALL, g, tasks, worlds)
            turn = seqs["_se_nudge"]
            rows = turn.seconds / turn.step_seconds
            assert turn.seconds <= 9.0 and rows == pytest.approx(round(rows))  # a row end
            assert seqs["_se_forward"].seconds == 3.0  # forward never stops
            stopped += turn.seconds < 9.0
            # the nominal replay of the saved length scores at least the robust objective
            nominal = replay(SMALL, cmap.channels, turn.pattern, "_se_nudge", turn.seconds)[1]
            assert nominal["objective"] >= f[1] - 1e-9
        assert stopped >= 1  # designs that turned far enough early stop early
    finally:
        TASKS.pop("_se_nudge", None)


def test_held_out_plays_as_evaluate_and_the_search_scores_up_to_the_stop() -> None:
    """`held_out` is evaluate's open-loop column (the turn to its 60 s limit, its last row
    held after the stop); `played_in` as the search scores is the replay up to the stop."""
    pytest.importorskip("torch")  # evaluate's player (`codesign.policy_eval`)
    from codesign.design_folder import Design, env_config
    from codesign.heldout import held_out, held_out_worlds, played_in
    from codesign.policy_eval import run_episodes
    from codesign.rollouts import replay
    from codesign.search import design_files
    from codesign.worlds import EVAL_SEED, EVALUATION_RANGES, draw_episode

    # The evaluate command's draws: one generator per episode spawned from the seed.
    spawned = np.random.SeedSequence(2026).spawn(3)
    assert held_out_worlds(3) == tuple(
        draw_episode(np.random.default_rng(s), EVALUATION_RANGES) for s in spawned
    )
    gene = random_gene(
        half_graph(SMALL), GeneSpec(tasks=TASK_NAMES, n_steps=2), np.random.default_rng(8)
    )
    cmap, seqs = design_files(SMALL, gene, TASK_NAMES)
    design = Design(Path("small"), SMALL, cmap, {}, seqs)
    rows = held_out(SMALL, cmap, seqs, n=6)
    searched = played_in(SMALL, cmap, seqs, held_out_worlds(6))
    assert [r.task for r in rows] == list(TASK_NAMES)
    for r, q in zip(rows, searched, strict=True):
        assert r.worlds == 6 and 0 <= r.falls <= 6 and 0 <= r.met <= 6
        task = get_task(r.task)
        nominal = run_episodes(design, task, env_config(design, task, False), 1, EVAL_SEED, None)
        cfg = env_config(design, task, True, ranges=EVALUATION_RANGES)
        perturbed = run_episodes(design, task, cfg, 6, EVAL_SEED, None)[0]
        assert r.nominal_objective == pytest.approx(nominal[0]["objective"][0], abs=1e-9)
        assert r.met == int(task.met(perturbed).sum()) and r.falls == perturbed["fallen"].sum()
        seq = seqs[r.task]
        at_stop = replay(SMALL, cmap.channels, seq.pattern, r.task, seq.seconds)[1]["objective"]
        assert q.nominal_objective == at_stop
    # The turn stops at 3 s of its 60 s limit: what its held row does after that counts.
    assert get_task("_se_turn").played_seconds(3.0) == 60.0
    assert rows[1].nominal_objective != searched[1].nominal_objective
