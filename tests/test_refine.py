"""The sequence refinement after the GA (`codesign.refine`): it never worsens a design, its
objectives are real, its restarts, climbs and pair flips."""

from __future__ import annotations

import numpy as np
import pytest
from ga_helpers import (
    SMALL,
    TASK_NAMES,
    run_generations,
    small_ga,
)

import codesign.refine as refine
from codesign.ga import GA, GAConfig
from codesign.gene import Gene, GeneSpec
from codesign.refine import constant_patterns, double_flips, refine_sequences, single_flips

pytestmark = pytest.mark.usefixtures("short_tasks")


def test_refinement_never_worsens_and_its_objectives_are_real() -> None:
    held = constant_patterns(2, 3)
    assert held.shape == (8, 2, 3) and (held[:, 0] == held[:, 1]).all()
    assert len({h.tobytes() for h in held}) == 8

    seq = np.zeros((2, 3), dtype=bool)
    flips = single_flips(seq)
    assert flips.shape == (6, 2, 3) and (flips.sum(axis=(1, 2)) == 1).all()
    pairs = double_flips(seq)
    assert pairs.shape == (15, 2, 3) and (pairs.sum(axis=(1, 2)) == 2).all()
    assert len({p.tobytes() for p in pairs}) == 15
    ga, ev = small_ga(seed=4)
    with ev:
        run_generations(ga, 2)
        g, f = ga.archive.genes[0], ga.archive.F[0]
        new, F, n, log = refine_sequences(g, f, TASK_NAMES, ev, 0, rounds=2, pairs=True)
        assert (F >= f).all() and n > 0 and len(log) >= 1
        again = ev([new], np.random.SeedSequence(9))[0]
    assert np.allclose(again, F)
    assert (new.half == g.half).all()


def test_refinement_restarts_try_random_and_mirrored_sequences_first() -> None:
    seen: list[np.ndarray] = []

    def fake(genes, seed, tasks):
        seen.extend(g.sequences[0] for g in genes)
        # objective: how many rows drive channel 2 like channel 1 (a mirrored gait scores 2)
        return np.array(
            [[float((g.sequences[0][:, 1] == g.sequences[0][:, 2]).sum())] for g in genes]
        )

    spec = GeneSpec(tasks=("_ga_forward",), n_steps=2)
    gene = GA(SMALL, spec, GAConfig(), 0, fake).random_genes(1)[0]
    gene.sequences[0][:, 1] = ~gene.sequences[0][:, 2]  # the worst start: 0
    new, F, n, log = refine_sequences(
        gene, np.zeros(1), ("_ga_forward",), fake, 0, rounds=0, restarts=16, mirror_pairs=((1, 2),)
    )
    assert n == 16 and len(seen) == 16 and log[0]["restarts"] == "_ga_forward"
    assert all((s[:, 1] == s[:, 2]).all() for s in seen[:8])  # half are mirrored
    assert F[0] == 2.0 and (new.sequences[0][:, 1] == new.sequences[0][:, 2]).all()
    assert (new.half == gene.half).all()


def test_refinement_climbs_from_several_starts_and_keeps_the_best_end() -> None:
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
