"""The GA: picking rules, elite pool, determinism, resume equivalence and a tiny end-to-end run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from codesign.commands import evolve as evolve_cmd
from codesign.ga import GA, GAConfig, pick, pick_order
from codesign.gene import Gene, GeneSpec
from codesign.rollouts import EvalConfig, Evaluator
from codesign.search import format_measures
from codesign.tasks import TASKS, get_task, register_task, tilt_task, turn_task
from export.design_files import load_channels, load_sequences
from sim.buildable import channel_problems
from sim.truss import load_truss

SMALL_PATH = "examples/small.json"
SMALL = load_truss(SMALL_PATH)
TASK_NAMES = ("_ga_forward", "_ga_turn", "_ga_tilt")


@pytest.fixture(scope="module", autouse=True)
def short_tasks():
    """Short versions of the table tasks so a run takes seconds, registered like a user would."""
    fwd = get_task("forward")
    register_task(type(fwd)(**{**fwd.__dict__, "name": "_ga_forward", "seconds": 3.0}))
    register_task(turn_task(90.0, name="_ga_turn", seconds=3.0))
    register_task(tilt_task(20.0, name="_ga_tilt", seconds=3.0))
    yield
    for n in TASK_NAMES:
        TASKS.pop(n, None)


def _ga(seed: int = 0, workers: int = 1, **cfg) -> tuple[GA, Evaluator]:
    spec = GeneSpec(tasks=TASK_NAMES, n_steps=2)
    ev = Evaluator(SMALL, EvalConfig(TASK_NAMES), workers=workers)
    conf = GAConfig(**{"population": 6, "generations": 4, "loop_generations": 2, **cfg})
    return GA(SMALL, spec, conf, seed, ev), ev


def _fingerprint(ga: GA) -> tuple:
    return (
        ga.evaluations,
        [g.key() for g in ga.archive.genes],
        ga.archive.F.round(12).tolist(),
        [g.key() for g in ga.survivors.genes],
        [g.key() for g in ga.elites.genes],
    )


def _run(ga: GA, n: int) -> None:
    for _ in range(n):
        ga.step()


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
    with pytest.raises(ValueError, match="unknown pick rule"):
        pick(F, tasks, "vibes")
    with pytest.raises(ValueError, match="not one of"):
        pick(F, tasks, "best:c")


def test_every_evaluated_design_is_buildable_and_archive_is_non_dominated() -> None:
    ga, ev = _ga(seed=3)
    with ev:
        _run(ga, 4)
    for g in ga.archive.genes + ga.survivors.genes:
        assert channel_problems(SMALL, ga.hg.expand(g.half)) == []
    F = ga.archive.F
    for i in range(len(F)):
        dominated = ((F >= F[i]).all(axis=1) & (F > F[i]).any(axis=1)).any()
        assert not dominated


def test_same_seed_same_run_and_worker_count_does_not_change_objectives() -> None:
    a, ev = _ga(seed=5)
    with ev:
        _run(a, 3)
    b, ev = _ga(seed=5)
    with ev:
        _run(b, 3)
    assert _fingerprint(a) == _fingerprint(b)
    c, ev = _ga(seed=5, workers=2)
    with ev:
        _run(c, 3)
    assert _fingerprint(c) == _fingerprint(a)
    d, ev = _ga(seed=6)
    with ev:
        _run(d, 3)
    assert _fingerprint(d) != _fingerprint(a)


def test_resume_from_checkpoint_equals_uninterrupted_run() -> None:
    whole, ev = _ga(seed=2)
    with ev:
        _run(whole, 5)
    first, ev = _ga(seed=2)
    with ev:
        _run(first, 3)
    state = json.loads(json.dumps(first.state()))
    second, ev = _ga(seed=2)
    second.load_state(state)
    with ev:
        _run(second, 2)
    assert _fingerprint(second) == _fingerprint(whole)


def test_checkpoint_refuses_other_settings() -> None:
    a, _ = _ga(seed=2)
    b, _ = _ga(seed=3)
    with pytest.raises(ValueError, match="seed"):
        b.load_state(a.state())
    c, _ = _ga(seed=2, population=8)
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
    fresh, ev = _ga(seed=4, reuse=False)
    with ev:
        _run(fresh, 4)
    reused, ev = _ga(seed=4)
    with ev:
        _run(reused, 4)
    assert _fingerprint(reused) == _fingerprint(fresh)
    assert fresh.rollouts == fresh.evaluations * 3
    assert reused.rollouts < fresh.rollouts
    # A resumed run rebuilds the memory from its pools and still reuses.
    again, ev = _ga(seed=4)
    again.load_state(json.loads(json.dumps(reused.state())))
    for pool in (again.survivors, again.elites, again.archive):
        for g, f in zip(pool.genes, pool.F, strict=True):
            assert [again.memo[again._task_key(g, k)] for k in range(3)] == f.tolist()
    assert len(again.memo) > 0


def test_random_search_evaluates_only_fresh_designs() -> None:
    ga, ev = _ga(seed=1, random_search=True)
    with ev:
        _run(ga, 2)
    assert ga.evaluations == 12


def test_only_the_ga_starts_posture_sequences_held() -> None:
    """The GA's random genes hold about half of lower's sequences; random search's never do."""
    spec = GeneSpec(tasks=("forward", "lower"), n_steps=4)
    held = {}
    for rs in (False, True):
        ga = GA(SMALL, spec, GAConfig(population=4, random_search=rs), 0, _fake_objectives)
        genes = ga._random(200)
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


def _invoke(args: list[str]):
    from codesign.cli import cli

    return CliRunner().invoke(cli, ["evolve", SMALL_PATH, *args], catch_exceptions=False)


def _args(out: Path, gens: int, specialists: int = 0) -> list[str]:
    total = gens + len(TASK_NAMES) * specialists  # --generations counts the specialist phase too
    return [
        "--tasks",
        ",".join(TASK_NAMES),
        "--population",
        "6",
        "--generations",
        str(total),
        "--loop",
        "2",
        "--steps",
        "2",
        "--workers",
        "1",
        "--refine",
        "1",
        "--specialists",
        str(specialists),
        "--out",
        str(out),
    ]


def test_evolve_end_to_end_and_resume(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = _invoke(_args(out, 2, specialists=1))  # 3 one-task generations, then 2 of all tasks
    assert r.exit_code == 0, r.output
    assert "gen    1/5 [specialist:_ga_forward]" in r.output and "gen    5/5  " in r.output
    for f in ("channels.json", "sequences.json", "pareto.json", "history.jsonl", "evolve.rrd"):
        assert (out / f).exists(), f
    cmap = load_channels(out / "channels.json", SMALL)
    seqs = load_sequences(out / "sequences.json", SMALL, cmap)
    assert set(seqs) == set(TASK_NAMES) and seqs["_ga_turn"].pattern.shape == (2, 3)
    pareto = json.loads((out / "pareto.json").read_text())
    assert pareto["format"] == "truss-pareto/1" and pareto["members"]
    assert set(pareto["members"][pareto["chosen"]]["objectives"]) == set(TASK_NAMES)
    from sim.rerun_truss import summarize_rrd

    rrd = summarize_rrd(out / "evolve.rrd")
    assert rrd["/objectives/_ga_turn/best"]["rows"] == 3  # its specialist generation too
    assert "generation" in rrd["/objectives/_ga_turn/best"]["timelines"]
    assert "generation" not in rrd["/replay/_ga_turn/joints"]["timelines"]
    assert _invoke(_args(out, 2, 1)).exit_code != 0  # refuses to overwrite without --resume
    r = _invoke([*_args(out, 3, 1), "--resume"])
    assert r.exit_code == 0, r.output
    assert "resuming at generation 5" in r.output
    hist = [json.loads(ln) for ln in (out / "history.jsonl").read_text().splitlines()]
    assert [h["generation"] for h in hist] == [1, 2, 3, 4, 5, 6]
    straight = tmp_path / "straight"
    assert _invoke(_args(straight, 3, 1)).exit_code == 0
    a = json.loads((out / "pareto.json").read_text())
    b = json.loads((straight / "pareto.json").read_text())
    assert a["members"] == b["members"] and a["evaluations"] == b["evaluations"]


def test_ctrl_c_keeps_the_last_generation(tmp_path: Path, monkeypatch) -> None:
    calls = {"n": 0}
    real = GA._evaluate

    def interrupting(self, genes):  # Ctrl-C in the third generation's evaluation
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, genes)

    monkeypatch.setattr(GA, "_evaluate", interrupting)
    out = tmp_path / "run"
    r = CliRunner().invoke(evolve_cmd.evolve, [SMALL_PATH, *_args(out, 5), "--no-rrd"])
    assert r.exit_code == 130
    assert "stopped by Ctrl-C after generation 2" in r.output
    ck = json.loads((out / "checkpoint.json").read_text())
    assert ck["generation"] == 2
    assert (out / "channels.json").exists()
    assert len((out / "history.jsonl").read_text().splitlines()) == 2


def test_simulate_replays_a_designed_task(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert _invoke([*_args(out, 1), "--no-rrd"]).exit_code == 0
    from codesign.cli import cli

    args = [
        "simulate",
        SMALL_PATH,
        "--channels",
        str(out / "channels.json"),
        "--sequences",
        str(out / "sequences.json"),
        "--task",
        "_ga_turn",
    ]
    r = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert "simulated 3.0 s" in r.output and "turn_error_deg=" in r.output
    pareto = json.loads((out / "pareto.json").read_text())
    replayed = pareto["chosen_replay"]["_ga_turn"]["objective"]
    assert f"objective {replayed:.4g} deg" in r.output
    for task in TASK_NAMES:  # every measure as evolve replayed it (same frames: largest tilt...)
        r = CliRunner().invoke(cli, [*args[:-1], task], catch_exceptions=False)
        line = format_measures(task, pareto["chosen_replay"][task])
        assert "  " + line in r.output.splitlines(), (task, line, r.output)
    bad = CliRunner().invoke(cli, [*args[:-1], "fly"])
    assert bad.exit_code != 0 and "no sequence for 'fly'" in bad.output


def test_refinement_never_worsens_and_its_objectives_are_real() -> None:
    from codesign.refine import constant_patterns, double_flips, refine_sequences, single_flips

    held = constant_patterns(2, 3)
    assert held.shape == (8, 2, 3) and (held[:, 0] == held[:, 1]).all()
    assert len({h.tobytes() for h in held}) == 8

    seq = np.zeros((2, 3), dtype=bool)
    flips = single_flips(seq)
    assert flips.shape == (6, 2, 3) and (flips.sum(axis=(1, 2)) == 1).all()
    pairs = double_flips(seq)
    assert pairs.shape == (15, 2, 3) and (pairs.sum(axis=(1, 2)) == 2).all()
    assert len({p.tobytes() for p in pairs}) == 15
    ga, ev = _ga(seed=4)
    with ev:
        _run(ga, 2)
        g, f = ga.archive.genes[0], ga.archive.F[0]
        new, F, n, log = refine_sequences(g, f, TASK_NAMES, ev, 0, rounds=2, pairs=True)
        assert (F >= f).all() and n > 0 and len(log) >= 1
        again = ev([new], np.random.SeedSequence(9))[0]
    assert np.allclose(again, F)
    assert (new.half == g.half).all()


def test_refinement_restarts_try_random_and_mirrored_sequences_first() -> None:
    from codesign.refine import refine_sequences

    seen: list[np.ndarray] = []

    def fake(genes, seed, tasks):
        seen.extend(g.sequences[0] for g in genes)
        # objective: how many rows drive channel 2 like channel 1 (a mirrored gait scores 2)
        return np.array(
            [[float((g.sequences[0][:, 1] == g.sequences[0][:, 2]).sum())] for g in genes]
        )

    spec = GeneSpec(tasks=("_ga_forward",), n_steps=2)
    gene = GA(SMALL, spec, GAConfig(), 0, fake)._random(1)[0]
    gene.sequences[0][:, 1] = ~gene.sequences[0][:, 2]  # the worst start: 0
    new, F, n, log = refine_sequences(
        gene, np.zeros(1), ("_ga_forward",), fake, 0, rounds=0, restarts=16, mirror_pairs=((1, 2),)
    )
    assert n == 16 and len(seen) == 16 and log[0]["restarts"] == "_ga_forward"
    assert all((s[:, 1] == s[:, 2]).all() for s in seen[:8])  # half are mirrored
    assert F[0] == 2.0 and (new.sequences[0][:, 1] == new.sequences[0][:, 2]).all()
    assert (new.half == gene.half).all()


def test_refinement_climbs_from_several_starts_and_keeps_the_best_end() -> None:
    from codesign.refine import refine_sequences

    # Held state 111 is a trap (20, every flip 0); held 011 (5) climbs 011/011 -> 111/011 (6)
    # -> 111/001 (25). One climb from the best start stays at 20; three starts reach 25.
    values = {"111111": 20.0, "011011": 5.0, "111011": 6.0, "111001": 25.0}

    def fake(genes, seed, tasks):
        keys = ["".join(str(int(b)) for b in g.sequences[0].ravel()) for g in genes]
        return np.array([[values.get(k, 0.0)] for k in keys])

    gene = Gene(np.zeros(3, dtype=np.int64), np.zeros((1, 2, 3), dtype=bool))
    ends = {}
    for starts in (1, 3):
        new, F, n, log = refine_sequences(
            gene, np.zeros(1), ("lower",), fake, 0, rounds=5, starts=starts
        )
        assert np.allclose(fake([new], None, None)[0], F)
        ends[starts] = F[0]
    assert ends == {1: 20.0, 3: 25.0}


def test_each_round_steps_every_tasks_best_climber_before_any_second_start() -> None:
    from codesign.refine import refine_sequences

    batches: list[tuple[str, int]] = []

    def fake(genes, seed, tasks):  # more bits set is better: every climb step improves
        batches.append((tasks[0], len(genes)))
        return np.array([[float(g.sequences[0].sum())] for g in genes])

    gene = Gene(np.zeros(3, dtype=np.int64), np.zeros((2, 2, 3), dtype=bool))
    refine_sequences(
        gene,
        np.zeros(2),
        ("_ga_forward", "lower"),
        fake,
        0,
        rounds=1,
        held=False,
        restarts=4,
        starts=2,
    )
    climbs = [t for t, n in batches if n == 6]  # single flips of 2 x 3 bits (restarts: 4)
    assert climbs == ["_ga_forward", "lower", "_ga_forward", "lower"]


def test_pair_flips_go_in_random_batches_and_the_first_batch_with_a_better_one_wins(
    monkeypatch,
) -> None:
    import codesign.refine as refine

    # From all-zero 2 x 3 bits only one pair flip scores (1.0); no single flip does.
    target = np.zeros((2, 3), dtype=bool)
    target[0, 1] = target[1, 2] = True
    batches: list[list[float]] = []

    def fake(genes, seed, tasks):
        batches.append([float((g.sequences[0] == target).all()) for g in genes])
        return np.array(batches[-1])[:, None]

    monkeypatch.setattr(refine, "PAIR_CHUNK", 4)
    gene = Gene(np.zeros(3, dtype=np.int64), np.zeros((1, 2, 3), dtype=bool))
    positions = set()
    for seed in range(6):
        batches.clear()
        new, F, n, log = refine.refine_sequences(
            gene, np.zeros(1), ("_ga_forward",), fake, seed, rounds=1, pairs=True
        )
        assert F[0] == 1.0 and (new.sequences[0] == target).all()
        sizes = [len(b) for b in batches]
        assert sizes[0] == 6 and all(z <= 4 for z in sizes[1:]) and n == sum(sizes)
        assert [max(b) for b in batches] == [0.0] * (len(batches) - 1) + [1.0]  # stops there
        positions.add(len(batches))
    assert len(positions) > 1  # the order is random: the winner is not always in one batch


def test_ga_vs_random_reads_the_random_run_at_as_many_designs(tmp_path: Path) -> None:
    from bench.ga_vs_random import compare

    tasks = ["forward", "turn_left"]
    ga_dir, rnd = tmp_path / "ga", tmp_path / "rnd"
    ga_dir.mkdir()
    rnd.mkdir()
    (ga_dir / "pareto.json").write_text(
        json.dumps(
            {
                "tasks": tasks,
                "truss_hash": "h",
                "chosen": 0,
                "rollouts": 150,
                "members": [{"objectives": {"forward": 0.9, "turn_left": -0.5}}],
            }
        )
    )
    (rnd / "checkpoint.json").write_text(
        json.dumps({"spec": {"tasks": tasks}, "truss_hash": "h", "config": {"random_search": True}})
    )
    lines = [
        {"rollouts": n, "best_ever": {"forward": f, "turn_left": t}}
        for n, f, t in ((100, 0.3, -3.0), (200, 0.5, -0.7), (300, 0.95, -0.1))
    ]
    (rnd / "history.jsonl").write_text("".join(json.dumps(h) + "\n" for h in lines))
    rows, n_ga, n_rand = compare(ga_dir, rnd)
    assert (n_ga, n_rand) == (150, 200)  # the first generation with >= 150 rollouts
    assert [r["random_best"] for r in rows] == [0.5, -0.7]
    assert rows[0]["verdict"] == "beats" and rows[0]["ratio"] == pytest.approx(1.8)
    assert rows[1]["verdict"] == "beats, within resolution"
    (rnd / "history.jsonl").write_text(json.dumps(lines[0]) + "\n")
    with pytest.raises(SystemExit, match="fewer than 150 random rollouts"):
        compare(ga_dir, rnd)
