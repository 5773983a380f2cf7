"""Sequence refinement of a chosen design: per-task bit-flip hill climbing, channels fixed.

Given a channel map, task k's objective depends only on sequence k, so the sequences can be
improved one task at a time without any trade-off between tasks. Each round evaluates every
single-bit flip of every still-improving task's sequence as one batch and keeps the best
flip when it beats the current sequence; a task stops at a local optimum of the single flips
or when its time is up. Pose tasks (`Task.pose`: lower, tilt) first try holding each of the
2^C valve states for the whole rollout, the smoothest way into a posture (a table lowering
level). With `restarts` R, every task first tries R random sequences (half of them driving
each mirror pair of channels alike, a straight gait on a symmetric truss) and keeps the best
if it beats its own: a layout found good at one task often has a far better sequence for
another than the hill climb can reach from the one it came with. This is our addition to
the paper's GA; every evaluation is counted, so baselines get the same budget.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from codesign.gene import Gene
from codesign.tasks import get_task

TaskEvaluate = Callable[[list[Gene], np.random.SeedSequence, tuple[str, ...]], np.ndarray]


BETTER = 1e-12  # a candidate replaces a task's sequence when it scores this much higher


def judge(
    evaluate: TaskEvaluate, genes: list[Gene], seed: np.random.SeedSequence, task: str, bar: float
) -> np.ndarray:
    """Objectives (N,) of one-task `genes` where they beat `bar`, elsewhere at most `bar`: the
    evaluator's `above` when it has one (`codesign.rollouts.Evaluator.above`: a design that
    cannot beat `bar` in the nominal world is not run in the others), else every objective.
    The refinement only asks which candidate beats the current sequence and by how much, so
    both give it the same climb."""
    above = getattr(evaluate, "above", None)
    if above is None:
        return evaluate(genes, seed, (task,))[:, 0]
    return above(genes, seed, task, bar)[:, 0]


def single_flips(seq: np.ndarray) -> np.ndarray:
    """Every pattern (S*C, S, C) that differs from seq (S, C) in exactly one bit."""
    S, C = seq.shape
    out = np.repeat(seq[None], S * C, axis=0)
    idx = np.arange(S * C)
    out[idx, idx // C, idx % C] ^= True
    return out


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
    held: bool = True,
    restarts: int = 0,
    mirror_pairs: tuple[tuple[int, int], ...] = (),
) -> tuple[Gene, np.ndarray, int, list[dict]]:
    """Hill-climb each task's sequence of `gene` (objectives F (K,)); returns the refined
    gene, its objectives, the number of evaluations and one log record per round. `held`
    first tries every held valve state on the pose tasks; `restarts` first tries that many
    random sequences per task, half of them copying channel a's column onto b for each
    (a, b) of `mirror_pairs`."""
    gene = gene.copy()
    F = np.asarray(F, dtype=np.float64).copy()
    n_eval = 0
    log = []
    S, C = gene.sequences.shape[1:]

    def score(k: int, cands: np.ndarray, key: tuple[int, ...]) -> np.ndarray:
        """Objectives of candidate sequences (P, S, C) for task k where they beat the
        current one (`judge`)."""
        nonlocal n_eval
        genes = [Gene(gene.half, c[None], gene.contraction) for c in cands]
        n_eval += len(genes)
        ss = np.random.SeedSequence(seed, spawn_key=key)
        return judge(evaluate, genes, ss, tasks[k], F[k] + BETTER)

    def adopt_best(k: int, cands: np.ndarray, key: tuple[int, ...]) -> None:
        """Evaluate candidate sequences for task k; take the best if it beats the current."""
        f = score(k, cands, key)
        best = int(np.argmax(f))
        if f[best] > F[k] + BETTER:
            gene.sequences[k] = cands[best]
            F[k] = f[best]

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

    active = list(range(len(tasks)))
    for r in range(rounds):
        if not active or should_stop():
            break
        improved = []
        for k in list(active):
            if should_stop():
                break
            cands = single_flips(gene.sequences[k])
            f = score(k, cands, (2, r, k))
            best = int(np.argmax(f))
            if f[best] > F[k] + BETTER:
                gene.sequences[k], F[k] = cands[best], float(f[best])
                improved.append(tasks[k])
            else:
                active.remove(k)  # a local optimum of the single flips
        log.append(
            {
                "round": r + 1,
                "improved": sorted(improved),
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
        ss = np.random.SeedSequence(seed, spawn_key=(3, k))
        f = judge(evaluate, genes, ss, tasks[k], F[k] + BETTER)
        n_eval += len(genes)
        b = int(np.argmax(f))
        if f[b] > F[k] + BETTER:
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
