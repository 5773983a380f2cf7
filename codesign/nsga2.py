"""NSGA-II selection: non-dominated sorting, crowding distance, survival and tournaments.

Follows Deb, Pratap, Agarwal and Meyarivan, "A fast and elitist multiobjective genetic
algorithm: NSGA-II", IEEE TEC 6(2), 2002. Pure numpy; no state, no randomness except through
an explicit ``numpy.random.Generator``.

Convention: every objective is MINIMISED here (Deb's convention). A caller whose objectives
are maximised (the co-design tasks are) passes ``-F``.

Choices the paper leaves open, fixed here:

- Dominance: ``a`` dominates ``b`` when ``a <= b`` in every objective and ``a < b`` in one.
  Identical rows therefore never dominate each other and always share a front.
- Fronts are index arrays in ascending index order, so the output does not depend on how the
  sort visits the population.
- Crowding distance is Deb's sum over objectives of ``(f[next] - f[prev]) / (f_max - f_min)``,
  not divided by the number of objectives (pymoo divides by it; the order is the same).
  Per objective the front is sorted stably, so among equal values the lower index comes
  first; the first and last of that order get ``+inf``. An objective whose range on the front
  is zero is skipped: it adds nothing, not even the boundary ``+inf``.
- Duplicates are handled as pymoo's ``FunctionalDiversity(..., filter_out_duplicates=True)``
  does: the distance is computed on the distinct rows only, the first occurrence (lowest
  index) of each row carries it, and every later copy gets 0, so survival drops copies first.
  (pymoo 0.6's default ``"cd"`` survival skips that filter; on fronts without copies the two
  agree.)
- A front of one or two rows is all ``+inf`` (both are boundary points), as in pymoo.
- Cutting the last front keeps the largest crowding distances; ties go to the lower index,
  or to a uniformly random order when a Generator is given.
- Constraints (optional ``violation``, one number >= 0 per row, 0 = feasible) follow Deb et
  al.'s constrained domination (Section VI of the same paper): a feasible row dominates every
  infeasible one, of two infeasible rows the smaller violation dominates, and two feasible
  rows compare by objectives; so do two infeasible rows of equal violation (as in pymoo's
  ``Dominator``: Deb leaves that case open). Without it (or with every violation 0) nothing
  changes.
"""

import numpy as np


def _as_objectives(F: np.ndarray) -> np.ndarray:
    """Return ``F`` as a finite float (N, M) array, or raise a ValueError saying what is wrong."""
    F = np.asarray(F, dtype=float)
    if F.ndim != 2:
        raise ValueError(f"objectives must be an (N, M) array, got shape {F.shape}")
    if not np.all(np.isfinite(F)):
        raise ValueError(
            "objectives contain NaN or inf; give failed evaluations a large finite penalty"
        )
    return F


def _as_violation(violation: np.ndarray | None, n: int) -> np.ndarray | None:
    """Return ``violation`` as a finite float (n,) array >= 0, or None, or raise saying why."""
    if violation is None:
        return None
    v = np.asarray(violation, dtype=float)
    if v.shape != (n,):
        raise ValueError(f"violation must have one entry per row ({n}), got shape {v.shape}")
    if not np.all(np.isfinite(v)) or (v < 0).any():
        raise ValueError("violation must be finite and >= 0 (0 = feasible)")
    return v


def domination_matrix(F: np.ndarray, violation: np.ndarray | None = None) -> np.ndarray:
    """Return D with ``D[i, j]`` true when row i dominates row j (minimisation), O(N^2) memory;
    with ``violation``, constrained domination (module docstring)."""
    F = _as_objectives(F)
    n = len(F)
    v = _as_violation(violation, n)
    all_le = np.ones((n, n), dtype=bool)
    any_lt = np.zeros((n, n), dtype=bool)
    for f in F.T:
        all_le &= f[:, None] <= f[None, :]
        any_lt |= f[:, None] < f[None, :]
    D = all_le & any_lt
    if v is None:
        return D
    return (v[:, None] < v[None, :]) | ((v[:, None] == v[None, :]) & D)


def fast_non_dominated_sort(F: np.ndarray, violation: np.ndarray | None = None) -> list[np.ndarray]:
    """Split rows of ``F`` into Pareto fronts, best first, by Deb's domination counting
    (constrained domination with ``violation``)."""
    D = domination_matrix(F, violation)
    n_dominators = D.sum(axis=0)
    unassigned = np.ones(len(D), dtype=bool)
    fronts: list[np.ndarray] = []
    while unassigned.any():
        front = np.flatnonzero(unassigned & (n_dominators == 0))
        fronts.append(front)
        unassigned[front] = False
        n_dominators -= D[front].sum(axis=0)
    return fronts


def _first_occurrences(F: np.ndarray) -> np.ndarray:
    """Return the sorted indices of the first occurrence of every distinct row of ``F``."""
    _, first = np.unique(F, axis=0, return_index=True)
    return np.sort(first)


def crowding_distance(F_front: np.ndarray) -> np.ndarray:
    """Return Deb's crowding distance of each row of one front; larger means more isolated."""
    F = _as_objectives(F_front)
    n, m = F.shape
    if n <= 2:
        return np.full(n, np.inf)
    unique = _first_occurrences(F)
    U = F[unique]
    order = np.argsort(U, axis=0, kind="stable")
    sorted_U = np.take_along_axis(U, order, axis=0)
    span = sorted_U[-1] - sorted_U[0]
    padded = np.vstack([np.full(m, -np.inf), sorted_U, np.full(m, np.inf)])
    with np.errstate(invalid="ignore", divide="ignore"):
        gap = (padded[2:] - padded[:-2]) / span
    gap[:, span == 0] = 0.0
    per_objective = np.empty_like(gap)
    np.put_along_axis(per_objective, order, gap, axis=0)
    distance = np.zeros(n)
    distance[unique] = per_objective.sum(axis=1)
    return distance


def rank_and_crowding(
    F: np.ndarray, violation: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Return each row's front number and its crowding distance within that front."""
    F = _as_objectives(F)
    rank = np.empty(len(F), dtype=int)
    crowding = np.empty(len(F))
    for k, front in enumerate(fast_non_dominated_sort(F, violation)):
        rank[front] = k
        crowding[front] = crowding_distance(F[front])
    return rank, crowding


def _descending_order(values: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """Return indices sorting ``values`` high to low; ties by index, or shuffled by ``rng``."""
    if rng is None:
        return np.argsort(-values, kind="stable")
    shuffle = rng.permutation(len(values))
    return shuffle[np.argsort(-values[shuffle], kind="stable")]


def select(
    F: np.ndarray,
    n_keep: int,
    rng: np.random.Generator | None = None,
    violation: np.ndarray | None = None,
) -> np.ndarray:
    """Return the indices of the ``n_keep`` NSGA-II survivors: whole fronts, then most crowded
    (fronts by constrained domination with ``violation``)."""
    F = _as_objectives(F)
    if not 0 <= n_keep <= len(F):
        raise ValueError(f"n_keep must be between 0 and the population size {len(F)}, got {n_keep}")
    kept: list[np.ndarray] = []
    n_kept = 0
    for front in fast_non_dominated_sort(F, violation):
        if n_kept == n_keep:
            break
        if n_kept + len(front) > n_keep:
            order = _descending_order(crowding_distance(F[front]), rng)
            front = front[order[: n_keep - n_kept]]
        kept.append(front)
        n_kept += len(front)
    return np.concatenate(kept) if kept else np.empty(0, dtype=int)


def binary_tournament(
    rank: np.ndarray, crowding: np.ndarray, n: int, rng: np.random.Generator
) -> np.ndarray:
    """Pick ``n`` parents, each the crowded-comparison winner of two distinct random members."""
    rank = np.asarray(rank)
    crowding = np.asarray(crowding, dtype=float)
    size = len(rank)
    if size == 0:
        raise ValueError("binary_tournament needs a non-empty population")
    if len(crowding) != size:
        raise ValueError(f"rank has {size} entries but crowding has {len(crowding)}")
    if size == 1:
        return np.zeros(n, dtype=int)
    a = rng.integers(0, size, n)
    b = (a + rng.integers(1, size, n)) % size
    a_wins = (rank[a] < rank[b]) | ((rank[a] == rank[b]) & (crowding[a] > crowding[b]))
    tie = (rank[a] == rank[b]) & (crowding[a] == crowding[b])
    a_wins |= tie & (rng.random(n) < 0.5)
    return np.where(a_wins, a, b)


def hypervolume_2d(F: np.ndarray, ref: tuple[float, float] | np.ndarray) -> float:
    """Return the exact area dominated by a minimised 2-objective set and bounded by ``ref``."""
    F = _as_objectives(F)
    ref = np.asarray(ref, dtype=float)
    if F.shape[1] != 2 or ref.shape != (2,):
        raise ValueError(
            f"hypervolume_2d needs (N, 2) objectives and a 2-vector ref, got "
            f"{F.shape} and {ref.shape}"
        )
    F = F[np.all(F < ref, axis=1)]
    if len(F) == 0:
        return 0.0
    F = F[np.lexsort((F[:, 1], F[:, 0]))]
    best_f2 = np.minimum.accumulate(F[:, 1])
    widths = np.diff(np.append(F[:, 0], ref[0]))
    return float(np.sum(widths * (ref[1] - best_f2)))
