"""Sequence refinement of a chosen design: per-task bit-flip hill climbing, channels fixed.

Given a channel map, task k's objective depends only on sequence k, so the sequences can be
improved one task at a time without any trade-off between tasks. Each round evaluates every
single-bit flip of every still-improving task's sequence as one batch and keeps the best
flip when it beats the current sequence; with `pairs`, when none does, the pairs of flips
(276 on the table's 4 x 6 bits) are tried in random order, `PAIR_CHUNK` a batch, and the
best of the first batch that holds a better sequence is kept; a task stops when neither improves (a local
optimum of both neighbourhoods) or its time is up. Pose tasks
(`Task.pose`: lower, tilt) first try holding each of the 2^C valve states for the whole
rollout, the smoothest way into a posture (a table lowering level). With `restarts` R, every
task first tries R random sequences (half of them driving each mirror pair of channels
alike, a straight gait on a symmetric truss) and keeps the best if it beats its own: a
layout found good at one task often has a far better sequence for another than the hill
climb can reach from the one it came with. With `starts` S, each task then climbs from its
S best distinct sequences side by side and keeps the best end. This is our
addition to the paper's GA (a memetic polish of the design it picks); every evaluation is
counted, so baselines get the same budget.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from codesign.gene import Gene
from codesign.tasks import get_task

# Pair flips per batch when climbing (276 on the table's 4 x 6 bits, in random order): a
# climb far from its optimum finds a better pair in the first batch or two instead of
# paying for all of them.
PAIR_CHUNK = 92

TaskEvaluate = Callable[[list[Gene], np.random.SeedSequence, tuple[str, ...]], np.ndarray]


def single_flips(seq: np.ndarray) -> np.ndarray:
    """Every pattern (S*C, S, C) that differs from seq (S, C) in exactly one bit."""
    S, C = seq.shape
    out = np.repeat(seq[None], S * C, axis=0)
    idx = np.arange(S * C)
    out[idx, idx // C, idx % C] ^= True
    return out


def double_flips(seq: np.ndarray) -> np.ndarray:
    """Every pattern (P, S, C) that differs from seq (S, C) in exactly two bits."""
    S, C = seq.shape
    i, j = np.triu_indices(S * C, k=1)
    out = np.repeat(seq.reshape(1, -1), len(i), axis=0)
    rows = np.arange(len(i))
    out[rows, i] ^= True
    out[rows, j] ^= True
    return out.reshape(-1, S, C)


def constant_patterns(n_steps: int, n_channels: int) -> np.ndarray:
    """Every pattern (2^C, S, C) that holds one valve state for all S rows."""
    states = (np.arange(2**n_channels)[:, None] >> np.arange(n_channels)) & 1
    return np.repeat(states.astype(bool)[:, None, :], n_steps, axis=1)


def refine_sequences(
    gene: Gene,
    F: np.ndarray,
    tasks: tuple[str, ...],
    evaluate: TaskEvaluate,
    seed: int,
    rounds: int,
    should_stop: Callable[[], bool] = lambda: False,
    pairs: bool = False,
    held: bool = True,
    restarts: int = 0,
    mirror_pairs: tuple[tuple[int, int], ...] = (),
    starts: int = 1,
) -> tuple[Gene, np.ndarray, int, list[dict]]:
    """Hill-climb each task's sequence of `gene` (objectives F (K,)); returns the refined
    gene, its objectives, the number of evaluations and one log record per round. `pairs`
    also tries every pair of flips when no single flip improves; `held` first tries every
    held valve state on the pose tasks; `restarts` first tries that many random sequences
    per task, half of them copying channel a's column onto b for each (a, b) of
    `mirror_pairs`. With `starts` S > 1, each task climbs from S sequences side by side (its
    best so far and the next best distinct ones the restarts and held states found) and
    keeps the best end: the climb from the best start is often not the best climb (on the
    table's best lowering layout, 1024 random gaits walked at most 0.77 m, and the climbs
    from the four best ended at 0.81-1.01 m, the best from the third)."""
    gene = gene.copy()
    F = np.asarray(F, dtype=np.float64).copy()
    n_eval = 0
    log = []
    S, C = gene.sequences.shape[1:]
    found: list[list[tuple[float, np.ndarray]]] = [[] for _ in tasks]  # other good starts

    def score(k: int, cands: np.ndarray, key: tuple[int, ...]) -> np.ndarray:
        """Objectives of candidate sequences (P, S, C) for task k."""
        nonlocal n_eval
        genes = [Gene(gene.half, c[None], gene.contraction) for c in cands]
        n_eval += len(genes)
        return evaluate(genes, np.random.SeedSequence(seed, spawn_key=key), (tasks[k],))[:, 0]

    def adopt_best(k: int, cands: np.ndarray, key: tuple[int, ...]) -> None:
        """Evaluate candidate sequences for task k; take the best if it beats the current,
        and keep the best few as climbing starts."""
        f = score(k, cands, key)
        top = np.argsort(-f, kind="stable")[:starts]
        found[k].extend((float(f[i]), cands[i]) for i in top)
        if f[top[0]] > F[k] + 1e-12:
            gene.sequences[k] = cands[top[0]]
            F[k] = f[top[0]]

    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(4,)))
    for k, name in enumerate(tasks):
        if restarts <= 0 or should_stop():
            break
        adopt_best(k, random_patterns(rng, restarts, S, C, mirror_pairs), (4, k))
        log.append({"round": 0, "restarts": name, "objective": float(F[k])})
    for k, name in enumerate(tasks):
        if not held or not get_task(name).pose or should_stop():
            continue
        adopt_best(k, constant_patterns(S, C), (3, k))
        log.append({"round": 0, "held_state": name, "objective": float(F[k])})

    # Climbers [task, sequence, objective]: each task's best, then its next best distinct
    # starts, in rounds that step every task's best climber first, then every task's second:
    # a deadline mid-round cuts the later starts, not the last tasks' best climbs.
    per_task: list[list[list]] = []
    for k in range(len(tasks)):
        keys = {gene.sequences[k].tobytes()}
        per_task.append([[k, gene.sequences[k].copy(), F[k]]])
        for f, c in sorted(found[k], key=lambda fc: -fc[0]):
            if len(keys) >= starts:
                break
            if c.tobytes() not in keys:
                keys.add(c.tobytes())
                per_task[k].append([k, c.copy(), f])
    climbers = [c[rank] for rank in range(starts) for c in per_task if rank < len(c)]
    order = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(6,)))

    def step(j: int, r: int) -> bool | None:
        """One climbing step of climber j: True if it moved, False at a local optimum,
        None when stopped before it knew. Single flips are one batch; pair flips go in
        random order, `PAIR_CHUNK` a batch, and the first batch holding a better one wins."""
        k, seq, f_now = climbers[j]
        for n_bits in (1, 2)[: 1 + pairs]:
            cands = single_flips(seq) if n_bits == 1 else double_flips(seq)
            chunk = len(cands)
            if n_bits == 2:
                cands, chunk = cands[order.permutation(len(cands))], PAIR_CHUNK
            for c0 in range(0, len(cands), chunk):
                if should_stop():
                    return None
                part = cands[c0 : c0 + chunk]
                f = score(k, part, (2, r, j, n_bits, c0))
                best = int(np.argmax(f))
                if f[best] > f_now + 1e-12:
                    climbers[j][1:] = [part[best], float(f[best])]
                    return True
        return False

    active = list(range(len(climbers)))
    for r in range(rounds):
        if not active or should_stop():
            break
        improved = []
        for j in list(active):
            moved = step(j, r)
            if moved:
                improved.append(tasks[climbers[j][0]])
            elif moved is False:
                active.remove(j)
        for k, seq, f_now in climbers:
            if f_now > F[k] + 1e-12:
                gene.sequences[k], F[k] = seq, f_now
        log.append(
            {
                "round": r + 1,
                "improved": sorted(set(improved)),
                "objectives": dict(zip(tasks, F.tolist(), strict=True)),
            }
        )
    return gene, F, n_eval, log


def screen_held(
    gene: Gene,
    F: np.ndarray,
    tasks: tuple[str, ...],
    evaluate: TaskEvaluate,
    seed: int,
    floor: np.ndarray,
    order: tuple[int, ...],
    should_stop: Callable[[], bool] = lambda: False,
) -> tuple[Gene, np.ndarray, int, list[dict]]:
    """Try every held valve state on the posture tasks `order` (task indices), one after the
    other, stopping at the first that ends below its `floor` (K,) (or when `should_stop()`);
    returns the gene with any better held state adopted, its objectives, the number of
    evaluations and one record per task tried. Screening this way costs a layout that cannot
    reach the first (scarcest) posture one batch of 2^C rollouts, not one per posture."""
    gene = gene.copy()
    F = np.asarray(F, dtype=np.float64).copy()
    held = constant_patterns(*gene.sequences.shape[1:])
    n_eval, log = 0, []
    for k in order:
        if should_stop():
            break
        genes = [Gene(gene.half, h[None], gene.contraction) for h in held]
        f = evaluate(genes, np.random.SeedSequence(seed, spawn_key=(3, k)), (tasks[k],))[:, 0]
        n_eval += len(genes)
        b = int(np.argmax(f))
        if f[b] > F[k] + 1e-12:
            gene.sequences[k], F[k] = held[b], f[b]
        log.append({"round": 0, "held_state": tasks[k], "objective": float(F[k])})
        if F[k] < floor[k]:
            break
    return gene, F, n_eval, log


def random_patterns(
    rng: np.random.Generator, n: int, S: int, C: int, mirror_pairs: tuple[tuple[int, int], ...]
) -> np.ndarray:
    """n random sequences (n, S, C), the first half driving each mirror pair (a, b) alike."""
    cands = rng.random((n, S, C)) < 0.5
    for a, b in mirror_pairs:
        cands[: n // 2, :, b] = cands[: n // 2, :, a]
    return cands
