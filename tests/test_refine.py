"""The sequence refinement after the GA (`codesign.refine`): it never worsens a design, its
objectives are real, its restarts and climbs."""

from __future__ import annotations

import numpy as np
import pytest
from ga_helpers import (
    SMALL,
    TASK_NAMES,
    run_generations,
    small_ga,
)

from codesign.ga import GA, GAConfig
from codesign.gene import Gene, GeneSpec
from codesign.refine import constant_patterns, refine_sequences, single_flips
from codesign.rollouts import EvalConfig, Evaluator
from codesign.worlds import draw_worlds

pytestmark = pytest.mark.usefixtures("short_tasks")


def test_refinement_never_worsens_and_its_objectives_are_real() -> None:
    held = constant_patterns(2, 3)
    assert held.shape == (8, 2, 3) and (held[:, 0] == held[:, 1]).all()
    assert len({h.tobytes() for h in held}) == 8

    seq = np.zeros((2, 3), dtype=bool)
    flips = single_flips(seq)
    assert flips.shape == (6, 2, 3) and (flips.sum(axis=(1, 2)) == 1).all()
    ga, ev = small_ga(seed=4)
    with ev:
        run_generations(ga, 2)
        g, f = ga.archive.genes[0], ga.archive.F[0]
        new, F, n, log = refine_sequences(g, f, TASK_NAMES, ev, 0, rounds=2)
        assert (F >= f).all() and n > 0 and len(log) >= 1
        again = ev([new], np.random.SeedSequence(9))[0]
    assert np.allclose(again, F)
    assert (new.half == g.half).all()


def test_the_climb_is_the_same_when_hopeless_candidates_skip_the_perturbed_worlds() -> None:
    """With several worlds the evaluator judges a candidate that cannot beat the current
    sequence by the nominal world alone (`Evaluator.above`): the refinement climbs exactly as
    it does on every candidate's full objective."""
    ga, plain = small_ga(seed=4)
    with plain:
        run_generations(ga, 2)
    g, f = ga.archive.genes[0], ga.archive.F[0]
    cfg = EvalConfig(TASK_NAMES, worlds=draw_worlds(1, 2))
    with Evaluator(SMALL, cfg) as ev:
        f = np.array(
            [
                ev([Gene(g.half, g.sequences[k : k + 1])], np.random.SeedSequence(0), (t,))[0, 0]
                for k, t in enumerate(TASK_NAMES)
            ]
        )
        runs = [
            refine_sequences(g, f, TASK_NAMES, how, 0, rounds=2, restarts=8)
            for how in (ev, lambda genes, seed, tasks: ev(genes, seed, tasks))
        ]
        assert ev.cut > 0
    (a, fa, na, la), (b, fb, nb, lb) = runs
    assert np.array_equal(a.sequences, b.sequences) and np.array_equal(fa, fb)
    assert na == nb and la == lb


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


def test_the_climb_keeps_the_best_single_flip_until_none_improves() -> None:
    # From 000/000: 100/000 (1) -> 110/000 (2) -> 110/001 (3), where every flip is worse.
    values = {"100000": 1.0, "110000": 2.0, "110001": 3.0}

    def fake(genes, seed, tasks):
        keys = ["".join(str(int(b)) for b in g.sequences[0].ravel()) for g in genes]
        return np.array([[values.get(k, 0.0)] for k in keys])

    gene = Gene(np.zeros(3, dtype=np.int64), np.zeros((1, 2, 3), dtype=bool))
    new, F, n, log = refine_sequences(
        gene, np.zeros(1), ("_ga_forward",), fake, 0, rounds=10, held=False
    )
    assert F[0] == 3.0 and np.allclose(fake([new], None, None)[0], F)
    assert [r["improved"] for r in log] == [["_ga_forward"]] * 3 + [[]]  # the 4th finds none
    assert n == 4 * 6  # four rounds of the six single flips, then it stops
