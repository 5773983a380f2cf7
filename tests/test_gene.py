"""Every gene that exists is buildable: property tests over random genes and mutations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from codesign.gene import (
    Gene,
    GeneSpec,
    grow_channels,
    hold_postures,
    mutate,
    mutate_channels,
    random_gene,
)
from codesign.half_graph import half_graph
from sim.buildable import channel_pieces, channel_problems
from sim.truss import load_truss

TRUSSES = {n: load_truss(f"examples/{n}.json") for n in ("table", "small")}
SPEC = GeneSpec(tasks=("forward", "turn_left", "lower", "tilt"), n_steps=4)


def _assert_buildable(truss, half) -> None:
    hg = half_graph(truss)
    full = hg.expand(half)
    assert channel_problems(truss, full) == []
    for c in range(truss.n_channels):  # the GA never empties a channel
        assert len(channel_pieces(truss, full, c)) == 1


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(TRUSSES)), seed=st.integers(0, 2**32 - 1))
def test_grown_channels_are_connected_and_symmetric(name: str, seed: int) -> None:
    truss = TRUSSES[name]
    _assert_buildable(truss, grow_channels(half_graph(truss), np.random.default_rng(seed)))


@settings(max_examples=40, deadline=None)
@given(
    name=st.sampled_from(sorted(TRUSSES)),
    seed=st.integers(0, 2**32 - 1),
    n_mutations=st.integers(1, 25),
    contraction=st.booleans(),
)
def test_mutated_genes_stay_buildable(name, seed, n_mutations, contraction) -> None:
    truss = TRUSSES[name]
    hg = half_graph(truss)
    spec = GeneSpec(tasks=SPEC.tasks, n_steps=3, evolve_contraction=contraction)
    rng = np.random.default_rng(seed)
    g = random_gene(hg, spec, rng)
    for _ in range(n_mutations):
        child = mutate(hg, g, spec, rng)
        assert child.key() != g.key()
        assert child.sequences.shape == (4, 3, truss.n_channels)
        if contraction:
            lv = truss.actuator.contraction_levels
            assert child.contraction.min() >= 1 and child.contraction.max() <= lv
        _assert_buildable(truss, child.half)
        g = child


def test_channel_mutation_moves_a_boundary_beam() -> None:
    hg = half_graph(TRUSSES["table"])
    rng = np.random.default_rng(1)
    half = grow_channels(hg, rng)
    moved, made = mutate_channels(hg, half, rng, n_moves=3)
    assert made == 3
    assert 1 <= int((moved != half).sum()) <= 3


def test_mutation_does_not_touch_the_parent() -> None:
    hg = half_graph(TRUSSES["small"])
    rng = np.random.default_rng(2)
    g = random_gene(hg, SPEC, rng)
    before = g.key()
    mutate(hg, g, SPEC, rng)
    assert g.key() == before


def test_same_seed_same_gene_and_json_round_trip() -> None:
    hg = half_graph(TRUSSES["table"])
    a = random_gene(hg, SPEC, np.random.default_rng(7))
    b = random_gene(hg, SPEC, np.random.default_rng(7))
    assert a.key() == b.key()
    assert Gene.from_json(a.to_json()).key() == a.key()


def test_self_mirrored_beams_take_self_mirrored_channels() -> None:
    truss = TRUSSES["table"]
    hg = half_graph(truss)
    half = grow_channels(hg, np.random.default_rng(5))
    assert set(half[hg.self_orbit].tolist()) <= set(truss.self_mirrored)


@pytest.mark.parametrize("name", sorted(TRUSSES))
def test_growth_reaches_every_channel(name: str) -> None:
    truss = TRUSSES[name]
    half = grow_channels(half_graph(truss), np.random.default_rng(0))
    assert set(half_graph(truss).expand(half)[~truss.passive].tolist()) == set(
        range(truss.n_channels)
    )


def test_mutation_changes_channels_or_one_sequence_and_crossover_mixes_tasks() -> None:
    from codesign.gene import crossover

    hg = half_graph(TRUSSES["table"])
    rng = np.random.default_rng(11)
    a, b = random_gene(hg, SPEC, rng), random_gene(hg, SPEC, rng)
    for _ in range(30):
        c = mutate(hg, a, SPEC, rng)
        changed_tasks = [k for k in range(4) if (c.sequences[k] != a.sequences[k]).any()]
        if (c.half != a.half).any():
            assert changed_tasks == []
        else:
            assert len(changed_tasks) == 1
    x = crossover(a, b, rng)
    assert (x.half == a.half).all()
    from_b = [(x.sequences[k] == b.sequences[k]).all() for k in range(4)]
    from_a = [(x.sequences[k] == a.sequences[k]).all() for k in range(4)]
    assert any(from_b) and all(p or q for p, q in zip(from_a, from_b, strict=True))


def _sequence_mutations(n: int, seed: int, **chances: float):
    """n (half graph, parent, child) of the table whose mutations change sequences only,
    by the sequence-mutation `chances` given (the others 0)."""
    hg = half_graph(TRUSSES["table"])
    base = dict(p_mirror_sequence=0.0, p_hold_sequence=0.0)
    spec = GeneSpec(tasks=SPEC.tasks, n_steps=4, p_channel_mutation=0.0, **{**base, **chances})
    rng = np.random.default_rng(seed)
    for _ in range(n):
        parent = random_gene(hg, spec, rng)
        yield hg, parent, mutate(hg, parent, spec, rng)


def test_mirror_sequence_mutation_drives_a_mirror_pair_alike() -> None:
    """With p_mirror_sequence = 1 a sequence mutation copies a channel onto its mirror (or,
    when they already agree, flips bits); the child always differs from its parent."""
    truss = TRUSSES["table"]
    mirrored = 0
    for _, parent, child in _sequence_mutations(50, 11, p_mirror_sequence=1.0):
        assert child.key() != parent.key()
        (k,) = np.flatnonzero((child.sequences != parent.sequences).any(axis=(1, 2)))
        changed = np.flatnonzero((child.sequences[k] != parent.sequences[k]).any(axis=0))
        pairs = [(a, b) for a, b in truss.mirror_pairs]
        if len(changed) == 1 and any(
            int(changed[0]) in p
            and np.array_equal(child.sequences[k][:, p[0]], child.sequences[k][:, p[1]])
            for p in pairs
        ):
            mirrored += 1
    assert mirrored >= 40  # the rest had the pair alike already and got bit flips


def test_hold_sequence_mutation_makes_a_posture() -> None:
    held = 0
    for _, parent, child in _sequence_mutations(30, 12, p_hold_sequence=1.0):
        assert child.key() != parent.key()
        held += any((seq == seq[0]).all() for seq in child.sequences)
    assert held == 30


def test_the_ga_starts_about_half_the_posture_sequences_held_and_no_gait() -> None:
    """`hold_postures` holds one row of lower's and tilt's sequences (chance p_hold_start)
    and leaves forward's and turn_left's alone; the GA uses it, random search does not."""
    hg = half_graph(TRUSSES["table"])
    rng = np.random.default_rng(13)
    held = np.zeros(4)
    for _ in range(200):
        g = hold_postures(random_gene(hg, SPEC, rng), SPEC, rng)
        held += [(seq == seq[0]).all() for seq in g.sequences]
    # a fair-coin 4 x 6 sequence holds its rows with odds 2^-18: forward and turn never do
    assert held[0] == held[1] == 0
    assert 70 <= held[2] <= 130 and 70 <= held[3] <= 130
    never = GeneSpec(tasks=SPEC.tasks, n_steps=4, p_hold_start=0.0)
    g = random_gene(hg, never, rng)
    assert hold_postures(g.copy(), never, rng).key() == g.key()
