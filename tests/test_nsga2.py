"""Tests of codesign.nsga2: agreement with pymoo, dominance properties and a ZDT1 run."""

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pymoo.core.population import Population
from pymoo.core.problem import Problem
from pymoo.indicators.hv import HV
from pymoo.operators.survival.rank_and_crowding import RankAndCrowding
from pymoo.operators.survival.rank_and_crowding.metrics import (
    FunctionalDiversity,
    calc_crowding_distance,
)
from pymoo.util.dominator import Dominator
from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

from codesign import nsga2

SIZES = [(1, 2), (2, 2), (3, 3), (10, 2), (40, 3), (100, 2), (100, 3), (100, 4), (250, 4)]


def dominates(a: np.ndarray, b: np.ndarray) -> bool:
    """Return whether a dominates b under minimisation, written independently of nsga2."""
    return bool(np.all(a <= b) and np.any(a < b))


def pymoo_fronts(F: np.ndarray) -> list[list[int]]:
    """Return pymoo's fronts (moocore ranking) as sorted index lists."""
    return [sorted(f.tolist()) for f in NonDominatedSorting().do(F.astype(float))]


def pymoo_python_fronts(F: np.ndarray) -> list[list[int]]:
    """Return the fronts of pymoo's pure-Python fast non-dominated sort, sorted."""
    nds = NonDominatedSorting(dominator=Dominator())
    return [sorted(f.tolist()) for f in nds.do(F.astype(float))]


def pymoo_crowding(F: np.ndarray) -> np.ndarray:
    """Return pymoo's duplicate-filtering crowding distance, rescaled to Deb's (no 1/M)."""
    diversity = FunctionalDiversity(calc_crowding_distance, filter_out_duplicates=True)
    return diversity.do(F.astype(float)) * F.shape[1]


def random_matrices(seed: int, integer: bool) -> list[np.ndarray]:
    """Return one matrix per size in SIZES, continuous or integer-valued with many duplicates."""
    rng = np.random.default_rng(seed)
    if integer:
        return [rng.integers(0, 4, size=s).astype(float) for s in SIZES]
    return [rng.random(s) for s in SIZES]


@pytest.mark.parametrize("integer", [False, True], ids=["continuous", "duplicates"])
@pytest.mark.parametrize("seed", range(5))
def test_fronts_match_pymoo(seed: int, integer: bool) -> None:
    """Fronts equal pymoo's, both its default (moocore) and its Python fast sort."""
    for F in random_matrices(seed, integer):
        ours = [sorted(f.tolist()) for f in nsga2.fast_non_dominated_sort(F)]
        assert ours == pymoo_fronts(F)
        assert ours == pymoo_python_fronts(F)


@pytest.mark.parametrize("integer", [False, True], ids=["continuous", "duplicates"])
@pytest.mark.parametrize("seed", range(5))
def test_crowding_matches_pymoo(seed: int, integer: bool) -> None:
    """Crowding distance on every front equals pymoo's, infinities included."""
    for F in random_matrices(seed, integer):
        for front in nsga2.fast_non_dominated_sort(F):
            ours = nsga2.crowding_distance(F[front])
            theirs = pymoo_crowding(F[front])
            np.testing.assert_array_equal(np.isinf(ours), np.isinf(theirs))
            finite = np.isfinite(ours)
            np.testing.assert_allclose(ours[finite], theirs[finite], rtol=1e-12, atol=1e-12)


def test_crowding_of_whole_matrix_matches_pymoo() -> None:
    """Crowding of a matrix that is not one front still matches (the formula is front-agnostic)."""
    for F in random_matrices(11, integer=True) + random_matrices(12, integer=False):
        ours = nsga2.crowding_distance(F)
        np.testing.assert_allclose(ours, pymoo_crowding(F), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_survivors_match_pymoo(seed: int) -> None:
    """On tie-free continuous matrices, the survivor set equals pymoo's RankAndCrowding."""
    rng = np.random.default_rng(seed)
    for n, m in [(40, 2), (100, 2), (100, 3), (120, 4)]:
        F = rng.random((n, m))
        n_keep = n // 2
        ours = nsga2.select(F, n_keep)
        rank, _ = nsga2.rank_and_crowding(F)
        cut = rank[ours].max()
        front = np.flatnonzero(rank == cut)
        d = np.sort(nsga2.crowding_distance(F[front]))[::-1]
        n_from_cut = np.count_nonzero(rank[ours] == cut)
        if n_from_cut < len(front) and d[n_from_cut - 1] == d[n_from_cut]:
            continue
        pop = Population.new("F", F)
        theirs = RankAndCrowding().do(
            Problem(n_var=1, n_obj=m),
            pop,
            n_survive=n_keep,
            return_indices=True,
            random_state=np.random.default_rng(seed),
        )
        assert sorted(ours.tolist()) == sorted(np.asarray(theirs).tolist())


def test_crowding_by_hand() -> None:
    """A small front with a duplicate and a zero-range objective gives Deb's values by hand."""
    F = np.array(
        [[0.0, 4.0, 1.0], [1.0, 2.0, 1.0], [0.0, 4.0, 1.0], [2.0, 1.0, 1.0], [4.0, 0.0, 1.0]]
    )
    d = nsga2.crowding_distance(F)
    assert np.isinf(d[0]) and np.isinf(d[4])
    assert d[2] == 0.0
    assert d[1] == pytest.approx((2 - 0) / 4 + (4 - 1) / 4)
    assert d[3] == pytest.approx((4 - 1) / 4 + (2 - 0) / 4)


def test_small_and_degenerate_fronts() -> None:
    """One or two rows are boundary points; three identical rows have no range and get 0."""
    assert np.all(np.isinf(nsga2.crowding_distance(np.zeros((1, 3)))))
    assert np.all(np.isinf(nsga2.crowding_distance(np.zeros((2, 3)))))
    np.testing.assert_array_equal(nsga2.crowding_distance(np.ones((3, 2))), np.zeros(3))
    assert nsga2.fast_non_dominated_sort(np.empty((0, 2))) == []
    assert nsga2.select(np.empty((0, 2)), 0).shape == (0,)


def test_invalid_input_raises() -> None:
    """NaN objectives, wrong shapes and impossible survivor counts raise with a message."""
    with pytest.raises(ValueError, match="NaN"):
        nsga2.fast_non_dominated_sort(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match=r"\(N, M\)"):
        nsga2.crowding_distance(np.zeros(3))
    with pytest.raises(ValueError, match="n_keep"):
        nsga2.select(np.zeros((3, 2)), 4)
    with pytest.raises(ValueError, match="2-vector"):
        nsga2.hypervolume_2d(np.zeros((3, 3)), (1.0, 1.0))


objective_matrices = st.one_of(
    arrays(
        np.int64,
        st.tuples(st.integers(1, 40), st.integers(1, 4)),
        elements=st.integers(0, 3),
    ),
    arrays(
        np.float64,
        st.tuples(st.integers(1, 40), st.integers(1, 4)),
        elements=st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False),
    ),
)


@settings(max_examples=300, deadline=None)
@given(objective_matrices)
def test_front_properties(F: np.ndarray) -> None:
    """Fronts partition the rows; none is dominated by its own or a later front; k-1 covers k."""
    F = F.astype(float)
    fronts = nsga2.fast_non_dominated_sort(F)
    assert sorted(np.concatenate(fronts).tolist()) == list(range(len(F)))
    assert all(len(f) > 0 for f in fronts)
    for k, front in enumerate(fronts):
        later = np.concatenate(fronts[k:])
        for i in front:
            assert not any(dominates(F[j], F[i]) for j in later)
            if k > 0:
                assert any(dominates(F[j], F[i]) for j in fronts[k - 1])
    rank = nsga2.rank_and_crowding(F)[0]
    for k, front in enumerate(fronts):
        assert np.all(rank[front] == k)


@settings(max_examples=300, deadline=None)
@given(objective_matrices)
def test_duplicates_share_a_front(F: np.ndarray) -> None:
    """Identical rows always get the same rank; only the first copy has nonzero crowding."""
    F = F.astype(float)
    rank, crowding = nsga2.rank_and_crowding(F)
    for i in range(len(F)):
        copies = np.flatnonzero(np.all(F == F[i], axis=1))
        assert np.all(rank[copies] == rank[i])
        front = rank == rank[i]
        if len(copies) > 1 and np.count_nonzero(front) > 2:
            assert np.all(crowding[copies[1:]] == 0.0)


@settings(max_examples=200, deadline=None)
@given(
    arrays(np.int64, st.tuples(st.integers(1, 40), st.integers(1, 4)), elements=st.integers(0, 20)),
    st.sampled_from([0.125, 0.5, 2.0, 1024.0]),
    st.integers(-1000, 1000),
)
def test_crowding_is_scale_invariant(F: np.ndarray, scale: float, shift: int) -> None:
    """Normalising by the range makes crowding invariant to a positive affine change of units."""
    F = F.astype(float)
    d = nsga2.crowding_distance(F)
    d_scaled = nsga2.crowding_distance(F * scale + shift)
    np.testing.assert_array_equal(np.isinf(d), np.isinf(d_scaled))
    np.testing.assert_allclose(d[np.isfinite(d)], d_scaled[np.isfinite(d)], atol=1e-9)
    assert np.all(d >= 0)


@settings(max_examples=200, deadline=None)
@given(objective_matrices, st.data())
def test_select_keeps_best_fronts(F: np.ndarray, data: st.DataObject) -> None:
    """Survivors are distinct, and no rejected row has a better rank or, in the cut, more room."""
    F = F.astype(float)
    n_keep = data.draw(st.integers(0, len(F)))
    seed = data.draw(st.one_of(st.none(), st.integers(0, 2**32 - 1)))
    rng = None if seed is None else np.random.default_rng(seed)
    kept = nsga2.select(F, n_keep, rng)
    assert len(kept) == n_keep == len(set(kept.tolist()))
    rejected = np.setdiff1d(np.arange(len(F)), kept)
    if n_keep == 0 or len(rejected) == 0:
        return
    rank = nsga2.rank_and_crowding(F)[0]
    cut = rank[kept].max()
    assert np.all(rank[rejected] >= cut)
    front = np.flatnonzero(rank == cut)
    d = dict(zip(front.tolist(), nsga2.crowding_distance(F[front]), strict=True))
    kept_cut = [d[i] for i in kept if rank[i] == cut]
    dropped_cut = [d[i] for i in rejected if rank[i] == cut]
    if dropped_cut:
        assert min(kept_cut) >= max(dropped_cut)


def test_select_is_deterministic_and_seeded() -> None:
    """Without a Generator ties go to the lower index; with one, the same seed repeats."""
    F = np.zeros((10, 2))
    np.testing.assert_array_equal(nsga2.select(F, 4), np.arange(4))
    a = nsga2.select(F, 4, np.random.default_rng(3))
    b = nsga2.select(F, 4, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    draws = {tuple(nsga2.select(F, 4, np.random.default_rng(s)).tolist()) for s in range(20)}
    assert len(draws) > 1


def test_binary_tournament_crowded_comparison() -> None:
    """The best wins every tournament it enters (chance 2/P), the worst none; seeds repeat."""
    size, n = 10, 200_000
    rank = np.arange(size)
    crowding = np.zeros(size)
    winners = nsga2.binary_tournament(rank, crowding, n, np.random.default_rng(0))
    counts = np.bincount(winners, minlength=size)
    assert counts[0] / n == pytest.approx(2 / size, abs=0.005)
    assert counts[-1] == 0
    equal_rank = nsga2.binary_tournament(np.zeros(size), -rank, n, np.random.default_rng(1))
    assert np.bincount(equal_rank, minlength=size)[-1] == 0
    tied = nsga2.binary_tournament(np.zeros(3), np.zeros(3), n, np.random.default_rng(2))
    np.testing.assert_allclose(np.bincount(tied) / n, 1 / 3, atol=0.01)
    again = nsga2.binary_tournament(rank, crowding, 50, np.random.default_rng(7))
    np.testing.assert_array_equal(
        again, nsga2.binary_tournament(rank, crowding, 50, np.random.default_rng(7))
    )
    np.testing.assert_array_equal(
        nsga2.binary_tournament(np.zeros(1), np.zeros(1), 5, np.random.default_rng(0)),
        np.zeros(5),
    )


@pytest.mark.parametrize("seed", range(5))
def test_hypervolume_matches_pymoo(seed: int) -> None:
    """The 2-D sweep equals pymoo's hypervolume, including points outside the reference box."""
    rng = np.random.default_rng(seed)
    for n in [1, 5, 50, 300]:
        F = rng.random((n, 2)) * 1.3
        ref = np.array([1.1, 1.1])
        inside = F[np.all(F < ref, axis=1)]
        expected = HV(ref_point=ref)(inside) if len(inside) else 0.0
        assert nsga2.hypervolume_2d(F, ref) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def zdt1(X: np.ndarray) -> np.ndarray:
    """Return ZDT1's two minimised objectives for decision vectors in [0, 1]^n."""
    f1 = X[:, 0]
    g = 1 + 9 * X[:, 1:].mean(axis=1)
    return np.column_stack([f1, g * (1 - np.sqrt(f1 / g))])


def sbx(
    parents_a: np.ndarray, parents_b: np.ndarray, rng: np.random.Generator, eta: float = 15.0
) -> np.ndarray:
    """SBX as in Deb's NSGA-II code: mate w.p. 0.9, cross and swap each variable w.p. 0.5."""
    shape = parents_a.shape
    u = rng.random(shape)
    beta = np.where(u <= 0.5, (2 * u) ** (1 / (eta + 1)), (1 / (2 * (1 - u))) ** (1 / (eta + 1)))
    crossed = (rng.random(shape) < 0.5) & (rng.random((shape[0], 1)) < 0.9)
    beta = np.where(crossed, beta, 1.0)
    child_a = 0.5 * ((1 + beta) * parents_a + (1 - beta) * parents_b)
    child_b = 0.5 * ((1 - beta) * parents_a + (1 + beta) * parents_b)
    swap = crossed & (rng.random(shape) < 0.5)
    child_a, child_b = np.where(swap, child_b, child_a), np.where(swap, child_a, child_b)
    return np.clip(np.vstack([child_a, child_b]), 0.0, 1.0)


def polynomial_mutation(X: np.ndarray, rng: np.random.Generator, eta: float = 20.0) -> np.ndarray:
    """Deb's polynomial mutation of each variable with probability 1/n, clipped to [0, 1]."""
    u = rng.random(X.shape)
    delta = np.where(u < 0.5, (2 * u) ** (1 / (eta + 1)) - 1, 1 - (2 * (1 - u)) ** (1 / (eta + 1)))
    mutate = rng.random(X.shape) < 1 / X.shape[1]
    return np.clip(X + np.where(mutate, delta, 0.0), 0.0, 1.0)


def true_zdt1_hypervolume(ref: tuple[float, float]) -> float:
    """Return the hypervolume of ZDT1's Pareto front f2 = 1 - sqrt(f1) from a dense sampling."""
    f1 = np.linspace(0.0, 1.0, 1_000_001)
    return nsga2.hypervolume_2d(np.column_stack([f1, 1 - np.sqrt(f1)]), ref)


def test_true_zdt1_hypervolume() -> None:
    """The sampled front's HV agrees with the integral 0.1 + 2/3 (f1 <= 1) + 0.1 * 1.1 (f1 > 1)."""
    assert true_zdt1_hypervolume((1.1, 1.1)) == pytest.approx(0.1 + 2 / 3 + 0.11, abs=1e-5)


@pytest.mark.slow
def test_zdt1_reaches_true_hypervolume() -> None:
    """NSGA-II with SBX and polynomial mutation gets within 2% of ZDT1's true hypervolume."""
    rng = np.random.default_rng(2002)
    n_pop, n_var, n_gen, ref = 100, 30, 250, (1.1, 1.1)
    start = time.perf_counter()
    X = rng.random((n_pop, n_var))
    F = zdt1(X)
    rank, crowding = nsga2.rank_and_crowding(F)
    for _ in range(n_gen):
        parents = nsga2.binary_tournament(rank, crowding, n_pop, rng)
        children = polynomial_mutation(sbx(X[parents[0::2]], X[parents[1::2]], rng), rng)
        X = np.vstack([X, children])
        F = np.vstack([F, zdt1(children)])
        keep = nsga2.select(F, n_pop, rng)
        X, F = X[keep], F[keep]
        rank, crowding = nsga2.rank_and_crowding(F)
    elapsed = time.perf_counter() - start
    ratio = nsga2.hypervolume_2d(F, ref) / true_zdt1_hypervolume(ref)
    print(f"ZDT1 hypervolume ratio {ratio:.4f} after {n_gen} generations in {elapsed:.1f} s")
    assert ratio >= 0.98
    assert elapsed < 60


@pytest.mark.parametrize("seed", range(5))
def test_constrained_domination_matches_pymoo(seed: int) -> None:
    """With a violation per row, domination and fronts equal pymoo's constrained ones
    (`Dominator.calc_domination_matrix_loop` with G = the violation), many rows tied."""
    rng = np.random.default_rng(seed)
    for n, m in ((1, 2), (7, 2), (30, 3), (60, 4)):
        F = rng.integers(0, 4, size=(n, m)).astype(float)
        v = np.where(rng.random(n) < 0.4, 0.0, rng.integers(1, 4, n).astype(float))
        M = Dominator.calc_domination_matrix_loop(F, v[:, None])
        np.testing.assert_array_equal(nsga2.domination_matrix(F, v), M == 1)
        fronts = nsga2.fast_non_dominated_sort(F, v)
        rank = np.empty(n, dtype=int)
        for k, f in enumerate(fronts):
            rank[f] = k
        # Every feasible row ranks before every infeasible one; infeasible by violation.
        if (v == 0).any() and (v > 0).any():
            assert rank[v == 0].max() < rank[v > 0].min()
        for i in range(n):
            for j in range(n):
                if v[i] < v[j]:
                    assert rank[i] < rank[j]


@settings(max_examples=200, deadline=None)
@given(objective_matrices, st.data())
def test_zero_violation_changes_nothing_and_select_prefers_feasible(
    F: np.ndarray, data: st.DataObject
) -> None:
    """All-feasible constrained sorting is plain sorting; survival keeps feasible rows first."""
    F = F.astype(float)
    n = len(F)
    zero = np.zeros(n)
    assert [f.tolist() for f in nsga2.fast_non_dominated_sort(F, zero)] == [
        f.tolist() for f in nsga2.fast_non_dominated_sort(F)
    ]
    v = np.array(data.draw(st.lists(st.sampled_from([0.0, 0.5, 2.0]), min_size=n, max_size=n)))
    n_keep = data.draw(st.integers(0, n))
    kept = nsga2.select(F, n_keep, np.random.default_rng(0), v)
    assert len(kept) == n_keep == len(set(kept.tolist()))
    rejected = np.setdiff1d(np.arange(n), kept)
    if n_keep and len(rejected):
        assert v[kept].max() <= v[rejected].min()


def test_violation_is_checked() -> None:
    F = np.zeros((3, 2))
    with pytest.raises(ValueError, match="one entry per row"):
        nsga2.select(F, 1, violation=np.zeros(2))
    with pytest.raises(ValueError, match=">= 0"):
        nsga2.rank_and_crowding(F, np.array([0.0, -1.0, 0.0]))
    with pytest.raises(ValueError, match="finite"):
        nsga2.rank_and_crowding(F, np.array([0.0, np.nan, 0.0]))
