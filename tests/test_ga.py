"""The GA: picking rules, elite pool, determinism, resume equivalence, memory, specialists."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ga_helpers import (
    SMALL,
    run_generations,
    small_ga,
)

from codesign.ga import GA, GAConfig, pick, pick_order
from codesign.gene import GeneSpec
from sim.buildable import channel_problems

pytestmark = pytest.mark.usefixtures("short_tasks")


def _fingerprint(ga: GA) -> tuple:
    return (
        ga.evaluations,
        [g.key() for g in ga.archive.genes],
        ga.archive.F.round(12).tolist(),
        [g.key() for g in ga.survivors.genes],
        [g.key() for g in ga.elites.genes],
    )


def test_pick_rules() -> None:
    F = np.array([[3.0, 0.0], [2.0, 2.0], [0.0, 3.0], [1.0, 1.0]])
    tasks = ("a", "b")
    assert pick(F, tasks) == 1  # second-best on both beats best-on-one
    assert pick(F, tasks, "best:b") == 2
    assert pick(F, tasks, "rank-sum") == 1
    # A tenth of a degree must not outrank half a metre once objectives are rounded.
    G = np.array([[0.5, -0.1], [1.0, -0.3]])
    assert pick(G, tasks) == 0  # exact ranks: a tie, broken by index
    assert pick(G, tasks, resolution=np.array([0.0, 1.0])) == 1
    # Beyond `enough` a task earns nothing: a 4-degree turn error ties with a 1-degree one,
    # so the design that lowers further wins.
    H = np.array([[-1.0, 0.05], [-4.0, 0.14]])
    assert pick(H, tasks) == 0  # exact ranks: a tie, broken by index
    assert pick(H, tasks, enough=np.array([-5.0, np.inf])) == 1
    # A design that reaches every task's floor comes before one that fails a task, whatever
    # its ranks: the best walker that cannot lower loses to a balanced one that can.
    J = np.array([[1.3, 0.06], [0.4, 0.18], [0.9, 0.02], [0.1, 0.2]])
    floor = np.array([0.2, 0.104])
    assert pick(J, tasks) == 0  # ranks: 0 and 1 tie at worst rank 3, 0 has the smaller sum
    assert pick(J, tasks, floor=floor) == 1
    assert pick_order(J, tasks, floor=floor).tolist()[:1] == [1]
    assert set(pick_order(J, tasks, floor=floor).tolist()) == {0, 1, 2, 3}
    assert pick(J, tasks, floor=np.array([5.0, 5.0])) == 0  # nobody reaches: the rule alone
    # With no member at every floor, `most_floors` puts more floors first: a design 0.17 deg
    # short of enough tilt ranks last on tilt, yet reaches three floors where the rule's
    # first reaches one. (A front of the table: forward m, turn deg, lower m, tilt deg.)
    K = np.array(
        [
            [-1.57, -72.7, -0.5, -0.40],
            [0.0, -78.2, -0.5, -2.49],
            [0.22, -39.6, 0.12, -12.2],
            [-2.5, -72.3, -0.5, -0.20],
            [-0.002, -78.4, 0.03, -0.11],
            [0.39, -3.6, 0.05, -2.67],
            [0.05, -720.0, -0.01, -0.57],
        ]
    )
    tasks4, floor4 = ("f", "t", "l", "p"), np.array([0.2, -10.0, 0.104, -5.0])
    scales = {
        "resolution": np.array([0.01, 1.0, 0.01, 1.0]),
        "enough": np.array([np.inf, -5.0, np.inf, -2.5]),
        "floor": floor4,
    }
    assert pick(K, tasks4, **scales) == 4
    assert pick_order(K, tasks4, **scales, most_floors=True).tolist()[:2] == [5, 2]
    assert pick(J, tasks, floor=floor, most_floors=True) == 1  # every floor is the most
    with pytest.raises(ValueError, match="unknown pick rule"):
        pick(F, tasks, "vibes")
    with pytest.raises(ValueError, match="not one of"):
        pick(F, tasks, "best:c")


def test_every_evaluated_design_is_buildable_and_archive_is_non_dominated() -> None:
    ga, ev = small_ga(seed=3)
    with ev:
        run_generations(ga, 4)
    for g in ga.archive.genes + ga.survivors.genes:
        assert channel_problems(SMALL, ga.hg.expand(g.half)) == []
    F = ga.archive.F
    for i in range(len(F)):
        dominated = ((F >= F[i]).all(axis=1) & (F > F[i]).any(axis=1)).any()
        assert not dominated


def test_same_seed_same_run_and_worker_count_does_not_change_objectives() -> None:
    a, ev = small_ga(seed=5)
    with ev:
        run_generations(a, 3)
    b, ev = small_ga(seed=5)
    with ev:
        run_generations(b, 3)
    assert _fingerprint(a) == _fingerprint(b)
    c, ev = small_ga(seed=5, workers=2)
    with ev:
        run_generations(c, 3)
    assert _fingerprint(c) == _fingerprint(a)
    d, ev = small_ga(seed=6)
    with ev:
        run_generations(d, 3)
    assert _fingerprint(d) != _fingerprint(a)


def test_resume_from_checkpoint_equals_uninterruptedrun_generations() -> None:
    whole, ev = small_ga(seed=2)
    with ev:
        run_generations(whole, 5)
    first, ev = small_ga(seed=2)
    with ev:
        run_generations(first, 3)
    state = json.loads(json.dumps(first.state()))
    second, ev = small_ga(seed=2)
    second.load_state(state)
    with ev:
        run_generations(second, 2)
    assert _fingerprint(second) == _fingerprint(whole)


def test_checkpoint_refuses_other_settings() -> None:
    a, _ = small_ga(seed=2)
    b, _ = small_ga(seed=3)
    with pytest.raises(ValueError, match="seed"):
        b.load_state(a.state())
    c, _ = small_ga(seed=2, population=8)
    with pytest.raises(ValueError, match="GA settings"):
        c.load_state(a.state())


def test_elite_pool_fills_then_seeds_a_loop() -> None:
    """Fake objectives (fast): the pool collects loop fronts, then replaces the population."""
    spec = GeneSpec(tasks=("x", "y"), n_steps=2)

    def fake(genes, seed):
        rng = np.random.default_rng([int.from_bytes(g.key()[:8], "little") for g in genes])
        return rng.random((len(genes), 2))

    ga = GA(SMALL, spec, GAConfig(population=4, loop_generations=2, reuse=False), 0, fake)
    sizes = []
    for _ in range(16):
        h = ga.step()
        sizes.append(h["elite_pool"])
    assert max(sizes) >= 1
    assert 0 in sizes[3:]  # emptied again when it seeded a loop
    assert ga.evaluations < 16 * 4  # elite-seeded loops evaluate no fresh random population


def test_reuse_gives_the_same_run_with_fewer_rollouts() -> None:
    """Reusing remembered (channels, task, sequence) objectives changes nothing but the work."""
    fresh, ev = small_ga(seed=4, reuse=False)
    with ev:
        run_generations(fresh, 4)
    reused, ev = small_ga(seed=4)
    with ev:
        run_generations(reused, 4)
    assert _fingerprint(reused) == _fingerprint(fresh)
    assert fresh.rollouts == fresh.evaluations * 3
    assert reused.rollouts < fresh.rollouts
    # A resumed run rebuilds the memory from its pools and still reuses.
    again, ev = small_ga(seed=4)
    again.load_state(json.loads(json.dumps(reused.state())))
    for pool in (again.survivors, again.elites, again.archive):
        for g, f in zip(pool.genes, pool.F, strict=True):
            assert [again.memo[again.task_key(g, k)] for k in range(3)] == f.tolist()
    assert len(again.memo) > 0


def test_random_search_evaluates_only_fresh_designs() -> None:
    ga, ev = small_ga(seed=1, random_search=True)
    with ev:
        run_generations(ga, 2)
    assert ga.evaluations == 12


def test_only_the_ga_starts_posture_sequences_held() -> None:
    """The GA's random genes hold about half of lower's sequences; random search's never do."""
    spec = GeneSpec(tasks=("forward", "lower"), n_steps=4)
    held = {}
    for rs in (False, True):
        ga = GA(SMALL, spec, GAConfig(population=4, random_search=rs), 0, _fake_objectives)
        genes = ga.random_genes(200)
        held[rs] = [
            sum((g.sequences[k] == g.sequences[k][0]).all() for g in genes) for k in range(2)
        ]
    assert held[False][0] < 10 and 70 <= held[False][1] <= 130
    assert held[True][1] < 10


def _fake_objectives(genes, seed, tasks=("x", "y")) -> np.ndarray:
    """Deterministic per (task, channels, that task's sequence), as a real rollout is."""
    out = np.zeros((len(genes), len(tasks)))
    for i, g in enumerate(genes):
        for j, t in enumerate(tasks):
            k = ("x", "y").index(t)
            seq = g.sequences[k] if len(g.sequences) > 1 else g.sequences[0]  # a one-task gene
            key = t.encode() + g.half.astype(np.int8).tobytes() + np.packbits(seq).tobytes()
            out[i, j] = np.random.default_rng(list(key)).random()
    return out


def test_specialist_phase_runs_each_task_alone_then_seeds_the_first_loop() -> None:
    spec = GeneSpec(tasks=("x", "y"), n_steps=2)
    cfg = GAConfig(population=6, generations=3, loop_generations=2, specialist_generations=3)
    ga = GA(SMALL, spec, cfg, 0, _fake_objectives)
    assert ga.specialist_total == 6 and ga.total_generations == 9
    records = [ga.step() for _ in range(6)]
    assert [h["phase"] for h in records] == ["specialist:x"] * 3 + ["specialist:y"] * 3
    for h, task in zip(records, ["x"] * 3 + ["y"] * 3, strict=True):
        assert list(h["objectives"]) == [task]  # only that task is simulated
    assert len(ga.archive) == 0  # nothing has every objective yet
    assert records[2]["best_ever"]["y"] is None
    # Survival by one objective keeps its best: the phase's best never drops.
    bests_x = [h["objectives"]["x"]["best"] for h in records[:3]]
    assert bests_x == sorted(bests_x)
    seeds = list(ga.elites.genes)
    assert len(seeds) == 2 * (ga.n_keep // 2)
    # Resuming mid-way through the next generation's inputs (NaN objectives in the
    # checkpoint) continues exactly.
    again = GA(SMALL, spec, cfg, 0, _fake_objectives)
    again.load_state(json.loads(json.dumps(ga.state())))
    h = ga.step()
    h2 = again.step()
    assert h["phase"] == "multi-task" and h == h2
    assert not np.isnan(ga.archive.F).any() and ga.elites.genes == []
    assert all(len(g.sequences) == 1 for g in seeds)  # one-task genes during the phase
    grown = ga.survivors.genes + ga.archive.genes
    took_part = [
        any(
            np.array_equal(s.half, g.half)
            and (
                np.array_equal(s.sequences[0], g.sequences[0])
                or np.array_equal(s.sequences[0], g.sequences[1])
            )
            for g in grown
        )
        for s in seeds
    ]
    assert any(took_part)  # the specialists, their other sequences added, took part
    best_x = max(_fake_objectives([g], None, ("x",))[0, 0] for g in seeds)
    assert ga.archive.F[:, 0].max() >= best_x  # the best specialist is on the front
    assert ga.specialist_total == 6


def _layout_can_hold(g) -> bool:
    """A third of the layouts, fixed by the channels alone."""
    return int(np.random.default_rng(list(g.half.astype(np.uint8))).integers(3)) == 0


def _tilt_held_all_on(genes, seed, tasks) -> np.ndarray:
    """forward: random; _ga_tilt: 0 deg error (its floor is -5) only for a layout that can hold
    and a sequence holding every valve open, -30 otherwise."""
    out = np.zeros((len(genes), len(tasks)))
    for i, g in enumerate(genes):
        for j, t in enumerate(tasks):
            seq = g.sequences[0]
            if t == "_ga_tilt":
                out[i, j] = 0.0 if _layout_can_hold(g) and seq.all() else -30.0
            else:
                out[i, j] = _fake_objectives([g], None, ("x",))[0, 0]
    return out


def _check_held_screen(screened: list[list]) -> list[bool]:
    """Each batch of a held-state screen is one layout with each of its 2^C held states; the
    screen goes on only while no layout reached the floor. Whether each layout can hold."""
    n_held = 2**SMALL.n_channels
    for genes in screened:
        assert len(genes) == n_held and all(np.array_equal(g.half, genes[0].half) for g in genes)
        held = {g.sequences[0][0].tobytes() for g in genes}
        assert len(held) == n_held and all(
            (g.sequences[0] == g.sequences[0][0]).all() for g in genes
        )
    can_hold = [_layout_can_hold(genes[0]) for genes in screened]
    assert not any(can_hold[:-1])
    return can_hold


def _screening_ga(**cfg) -> tuple[GA, list]:
    """A GA on a walking task and a tilt only some layouts hold, with every valve open
    (`_tilt_held_all_on`; 20 genes, one specialist generation per task), and the (tasks,
    genes) of every evaluation it asks for."""
    calls: list = []

    def evaluate(genes, seed, tasks):
        calls.append((tasks, genes))
        return _tilt_held_all_on(genes, seed, tasks)

    spec = GeneSpec(tasks=("_ga_forward", "_ga_tilt"), n_steps=2)
    config = GAConfig(population=20, generations=2, specialist_generations=1, **cfg)
    return GA(SMALL, spec, config, 3, evaluate), calls


@pytest.mark.parametrize("screen, cap_layouts", [(16, None), (2, None), (0, None), (16, 2.5)])
def test_posture_specialists_start_by_trying_every_held_state(
    screen: int, cap_layouts: float | None
) -> None:
    """The first generation of a posture task's specialists tries layouts with each of the
    2^C held states, one layout per batch, until one reaches the floor, `posture_screen`
    layouts are tried or the next would pass `screen_rollouts`; the other random genes follow
    in one batch. A walking task's first generation is random genes only."""
    n_held = 2**SMALL.n_channels
    cap = None if cap_layouts is None else int(cap_layouts * n_held)
    ga, calls = _screening_ga(posture_screen=screen, screen_rollouts=cap)
    ga.step()
    assert [(t, len(g)) for t, g in calls] == [(("_ga_forward",), 20)]
    ga.step()
    tilt = [g for t, g in calls[1:]]
    screened, rest = tilt[:-1], tilt[-1]
    can_hold = _check_held_screen(screened)
    most = screen if cap is None else min(screen, cap // n_held)
    assert len(screened) <= most
    if screened and not can_hold[-1]:
        assert len(screened) == most
    assert len(rest) == 20 - len(screened)
    assert ga.rollouts == 20 + len(screened) * n_held + len(rest)
    everything = [g for genes in tilt for g in genes]
    assert ga.best_ever[1] == _tilt_held_all_on(everything, None, ("_ga_tilt",)).max()
    # This seed's screen of 16 finds a layout that holds on its third try; two tries
    # with held states (two layouts, or a cap that pays for two and a half) are not enough.
    want = {16: [3, True], 2: [2, False], 0: [0, False]}[screen] if cap is None else [2, False]
    assert [len(screened), any(can_hold)] == want


def _descends(g, parents) -> bool:
    """Whether g is one of `parents` or one mutation from one: the same channels (a sequence
    mutated) or the same sequences (the channels moved)."""
    return any(
        np.array_equal(g.half, p.half) or np.array_equal(g.sequences, p.sequences) for p in parents
    )


def test_specialist_stages_build_on_each_other_then_seed_the_first_loop() -> None:
    """Tasks the registry does not know have no floor and are not postures: the stages take
    them last named first, each simulating its own task and the earlier stages' ones."""
    spec = GeneSpec(tasks=("x", "y"), n_steps=2)
    cfg = GAConfig(
        population=6, generations=3, loop_generations=2, specialist_generations=3, stages=True
    )
    ga = GA(SMALL, spec, cfg, 0, _fake_objectives)
    assert ga.specialist_total == 6 and ga.total_generations == 9
    records, first = [], []
    for _ in range(6):
        records.append(ga.step())
        if len(records) == 3:
            first = list(ga.survivors.genes)
        if len(records) == 4:  # the second stage starts from the first stage's survivors
            assert all(_descends(g, first) for g in ga.survivors.genes)
    assert [h["phase"] for h in records] == ["specialist:y"] * 3 + ["specialist:x"] * 3
    for h, tasks in zip(records, [["y"]] * 3 + [["x", "y"]] * 3, strict=True):
        assert sorted(h["objectives"]) == tasks  # the stages' tasks so far are simulated
    assert len(ga.archive) == 0  # nothing has every objective yet
    assert records[2]["best_ever"]["x"] is None
    # Survival by the stage's objective (no floors to keep) keeps its best.
    for stage, t in ((records[:3], "y"), (records[3:], "x")):
        bests = [h["objectives"][t]["best"] for h in stage]
        assert bests == sorted(bests)
    assert ga.spec_task == 2 and len(ga.elites) == ga.n_keep
    assert not np.isnan(ga.elites.F).any()
    seeds = [g.key() for g in ga.elites.genes]
    # Resuming after the phase continues exactly.
    again = GA(SMALL, spec, cfg, 0, _fake_objectives)
    again.load_state(json.loads(json.dumps(ga.state())))
    h = ga.step()
    h2 = again.step()
    assert h["phase"] == "multi-task" and h == h2
    assert not np.isnan(ga.archive.F).any() and ga.elites.genes == []
    grown = {g.key() for g in ga.survivors.genes + ga.archive.genes}
    assert grown & set(seeds)  # the last stage's survivors took part in the first loop


def test_a_later_stage_keeps_the_designs_reaching_an_earlier_stage_floor() -> None:
    """_ga_tilt (a posture, floor -5) is the first stage. In the _ga_forward stage the one
    layouts that can hold the tilt walk worst of all (a fake that pays forward only to the
    others): ranked by forward alone they would be dropped; ranked by the floors they keep
    first, they survive the stage and seed the multi-task loop."""

    def evaluate(genes, seed, tasks):
        out = _tilt_held_all_on(genes, seed, tasks)
        for j, t in enumerate(tasks):
            if t == "_ga_forward":
                holds = np.array([_layout_can_hold(g) for g in genes])
                out[:, j] = np.where(holds, 0.0, 1.0 + 0.01 * out[:, j])
        return out

    spec = GeneSpec(tasks=("_ga_forward", "_ga_tilt"), n_steps=2)
    cfg = GAConfig(population=20, generations=2, specialist_generations=3, stages=True)
    ga = GA(SMALL, spec, cfg, 3, evaluate)
    for _ in range(6):
        h = ga.step()
    assert h["phase"] == "specialist:_ga_forward" and ga.stage_order == [1, 0]
    assert ga.best_ever[0] > 1.0  # the stage saw walkers that miss the tilt...
    assert (ga.elites.F[:, 1] >= -5.0).all()  # ...and kept the designs that hold it


@pytest.mark.parametrize("screen", [16, 2, 0])
def test_a_posture_stage_comes_first_and_starts_by_trying_every_held_state(screen: int) -> None:
    """The posture task is the first stage; its first generation tries layouts with each of
    the 2^C held states, one layout per batch, until one reaches the floor or
    `posture_screen` layouts are tried; the other random genes follow in one batch. The next
    stage (the walking task) simulates only its own task: the posture's are remembered."""
    ga, calls = _screening_ga(posture_screen=screen, stages=True)
    h = ga.step()
    assert h["phase"] == "specialist:_ga_tilt" and {t for t, _ in calls} == {("_ga_tilt",)}
    tilt = [g for t, g in calls]
    screened, rest = tilt[:-1], tilt[-1]
    n_held = 2**SMALL.n_channels
    can_hold = _check_held_screen(screened)
    tried = 20 - len(rest)  # layouts screened (a repeated layout's states are remembered)
    assert len(screened) <= tried <= screen
    if not any(can_hold):
        assert tried == screen
    assert ga.rollouts == len(screened) * n_held + len(rest)
    everything = [g for genes in tilt for g in genes]
    assert ga.best_ever[1] == _tilt_held_all_on(everything, None, ("_ga_tilt",)).max()
    calls.clear()
    assert ga.step()["phase"] == "specialist:_ga_forward"
    assert calls and all(t == ("_ga_forward",) or len(g) < 20 for t, g in calls)
    # This seed's screen of 16 finds a layout that holds on its eighth try; two tries
    # with held states are not enough.
    assert [tried, any(can_hold)] == {16: [8, True], 2: [2, False], 0: [0, False]}[screen]


def test_specialist_phase_is_off_for_one_task_and_random_search() -> None:
    one = GA(
        SMALL,
        GeneSpec(tasks=("x",), n_steps=2),
        GAConfig(specialist_generations=5),
        0,
        _fake_objectives,
    )
    assert one.specialist_total == 0
    rnd = GA(
        SMALL,
        GeneSpec(tasks=("x", "y"), n_steps=2),
        GAConfig(specialist_generations=5, random_search=True),
        0,
        _fake_objectives,
    )
    assert rnd.specialist_total == 0
