"""The gene of one design, its channel-growing initialisation and its mutation (Appendix B).

A `Gene` holds a channel for every orbit of the half graph (`codesign.half_graph`), one
open-loop valve sequence per task (n_steps x n_channels bits, looped during a rollout) and,
optionally, a contraction setting per orbit (1..levels, equal on both mirror beams). Every
gene this module makes is buildable: each channel is one connected piece and the map is
mirror-symmetric (`sim.buildable.channel_problems` finds nothing; the property tests check it).

Choices where the paper's pseudo-code is loose:

- Seeding loops over channels (the paper's `for gamma = 0 to n_e - 1` means n_gamma - 1):
  a self-mirrored channel is seeded on a random self-mirrored beam, each mirror pair once on a
  random orbit of two beams, which of the two channels lands on the representative chosen at
  random. Every channel starts non-empty and stays so.
- Growing picks a random unassigned orbit touching an assigned beam, then a random channel
  among those of the beams it touches (a self-mirrored orbit only takes self-mirrored
  channels). If only self-mirrored orbits without a self-mirrored neighbour remain the growth
  is stuck; it restarts with fresh draws from the same generator, up to `max_tries` times.
- Channel mutation lists every (orbit, neighbouring channel) move, shuffles it, and applies
  the first move after which every touched channel is still one connected piece and no
  channel is empty (the paper's loop has no exit once a move is found, and none when no move
  exists). When no move exists the channels stay as they are and a sequence mutates instead.
- A mutation changes the channels or one task's sequence, not both (see `mutate`).
- Our addition: a sequence mutation sometimes mirrors one channel's column onto its mirror
  channel (`p_mirror_sequence`). On a mirror-symmetric truss with a symmetric channel layout
  a sequence that drives every mirror pair alike moves the truss symmetrically: it keeps its
  heading while walking and its tabletop free of roll while lowering, which random bit
  flips find with odds of 2^-(steps x pairs) (1 in 256 on the table). It is one more move,
  not a constraint: turning needs unlike pairs and bit flips still break the symmetry.
  Likewise a sequence mutation sometimes holds one of its rows for the whole sequence
  (`p_hold_sequence`): the smoothest way into a posture (lowering, tilting), which bit flips
  reach with odds of 2^-((steps - 1) x channels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codesign.half_graph import HalfGraph
from sim.buildable import channel_pieces
from sim.errors import TrussError


class GrowthError(TrussError, ValueError):
    """Channel growing could not assign every beam: the truss file leaves no buildable
    layout (a user's mistake, which `truss-codesign check` names, not a program error)."""


@dataclass(frozen=True)
class GeneSpec:
    """Shape of a gene: which tasks have a sequence, how long, whether contraction evolves."""

    tasks: tuple[str, ...]
    n_steps: int = 4
    evolve_contraction: bool = False
    channel_moves: int = 2  # most channel reassignments per channel mutation (at least 1)
    p_channel_mutation: float = 0.3  # chance that a mutation moves channels (else sequences)
    extra_bit_flips: float = 0.5  # Poisson mean of flips beyond the first in a sequence mutation
    p_crossover: float = 0.3  # chance that a child takes some tasks' sequences from a partner
    p_mirror_sequence: float = 0.25  # chance that a sequence mutation mirrors a channel column
    p_hold_sequence: float = 0.1  # chance that a sequence mutation holds one row throughout
    p_hold_start: float = 0.5  # chance that the GA starts a posture task's sequence held


@dataclass(eq=False)
class Gene:
    """One design: half-graph channels (H,), sequences (K, S, C) bool, contraction (H,) or None."""

    half: np.ndarray
    sequences: np.ndarray
    contraction: np.ndarray | None = None

    def copy(self) -> Gene:
        return Gene(
            self.half.copy(),
            self.sequences.copy(),
            None if self.contraction is None else self.contraction.copy(),
        )

    def key(self) -> bytes:
        """Bytes identifying the gene (duplicate detection)."""
        c = b"" if self.contraction is None else self.contraction.astype(np.int8).tobytes()
        return self.half.astype(np.int8).tobytes() + np.packbits(self.sequences).tobytes() + c

    def to_json(self) -> dict:
        return {
            "half": self.half.tolist(),
            "sequences": self.sequences.astype(int).tolist(),
            "contraction": None if self.contraction is None else self.contraction.tolist(),
        }

    @staticmethod
    def from_json(d: dict) -> Gene:
        c = d.get("contraction")
        return Gene(
            np.array(d["half"], dtype=np.int64),
            np.array(d["sequences"], dtype=bool),
            None if c is None else np.array(c, dtype=np.int64),
        )


def grow_channels(hg: HalfGraph, rng: np.random.Generator, max_tries: int = 100) -> np.ndarray:
    """Random buildable half-graph assignment (H,) by channel growing. Raises GrowthError
    naming the beams no channel can take: active self-mirrored beams when the truss has no
    self-mirrored channel, or those no channel grew to in `max_tries` tries."""
    lone = hg.reps[hg.self_orbit]
    if len(lone) and not len(hg.self_channels):
        raise GrowthError(
            f"beams {_some(lone)} are active and their own mirror (in or across the mirror "
            "plane), so only a self-mirrored channel can hold them, and channels.self_mirrored "
            "is empty: add a self-mirrored channel, or make those beams passive"
        )
    stuck = np.zeros(0, dtype=np.int64)
    for _ in range(max_tries):
        half = _grow_once(hg, rng)
        if (half >= 0).all():
            return half
        stuck = np.union1d(stuck, hg.reps[half < 0])
    raise GrowthError(
        f"channel growing failed {max_tries} times: no channel reached beams {_some(stuck)} (a "
        "channel grows only through joints of the active beams it holds, and a self-mirrored "
        "beam takes only a self-mirrored channel): join them to more active beams, add a "
        "self-mirrored channel, or make them passive"
    )


def _some(beams: np.ndarray, n: int = 8) -> str:
    """Beam indices as text, the first n of them."""
    b = [int(x) for x in beams]
    return ", ".join(map(str, b[:n])) + (f" (and {len(b) - n} more)" if len(b) > n else "")


def _grow_once(hg: HalfGraph, rng: np.random.Generator) -> np.ndarray:
    """One try of channel growing: the assignment (H,), -1 where the growth got stuck."""
    H = hg.n_orbits
    half = np.full(H, -1, dtype=np.int64)
    full = np.full(hg.truss.n_beams, -1, dtype=np.int64)
    cm = hg.channel_mirror

    def assign(o: int, c: int) -> None:
        half[o] = c
        full[hg.reps[o]] = c
        full[hg.mates[o]] = c if hg.self_orbit[o] else cm[c]

    self_free = list(np.flatnonzero(hg.self_orbit))
    pair_free = list(np.flatnonzero(~hg.self_orbit))
    if len(self_free) < len(hg.self_channels) or len(pair_free) < len(hg.pair_channels):
        raise GrowthError(
            f"truss {hg.truss.name!r} has {len(self_free)} self-mirrored and {len(pair_free)} "
            f"mirrored beam orbits, too few to seed {len(hg.self_channels)} self-mirrored "
            f"channels and {len(hg.pair_channels)} mirror pairs"
        )
    for c in hg.self_channels.tolist():
        assign(int(self_free.pop(rng.integers(len(self_free)))), c)
    for c in hg.pair_channels.tolist():
        o = int(pair_free.pop(rng.integers(len(pair_free))))
        assign(o, c if rng.random() < 0.5 else int(cm[c]))

    while (half < 0).any():
        options: list[tuple[int, np.ndarray]] = []
        for o in np.flatnonzero(half < 0).tolist():
            nb = full[hg.neighbours[hg.reps[o]]]
            chans = np.unique(nb[nb >= 0])
            if hg.self_orbit[o]:
                chans = chans[cm[chans] == chans]
            if len(chans):
                options.append((o, chans))
        if not options:
            return half
        o, chans = options[rng.integers(len(options))]
        assign(o, int(chans[rng.integers(len(chans))]))
    return half


def random_sequences(spec: GeneSpec, n_channels: int, rng: np.random.Generator) -> np.ndarray:
    """Random valve sequences (K, S, C) bool, each bit a fair coin."""
    return rng.random((len(spec.tasks), spec.n_steps, n_channels)) < 0.5


def hold_postures(gene: Gene, spec: GeneSpec, rng: np.random.Generator) -> Gene:
    """The GA's start for posture tasks (`Task.pose`): each one's sequence, with chance
    `p_hold_start`, holds one of its rows throughout (in place; returns the gene). A held
    valve state settles into a posture that stays; random rows rarely do, and the lower and
    tilt objectives count a posture only when it is held over the rollout's last seconds."""
    from codesign.tasks import TASKS

    for k, name in enumerate(spec.tasks):
        task = TASKS.get(name)  # a name the registry does not know is no posture
        if task is not None and task.pose and rng.random() < spec.p_hold_start:
            seq = gene.sequences[k]
            seq[:] = seq[int(rng.integers(len(seq)))]
    return gene


def random_gene(hg: HalfGraph, spec: GeneSpec, rng: np.random.Generator) -> Gene:
    """A random buildable gene: grown channels, random sequences, random contraction."""
    half = grow_channels(hg, rng)
    seq = random_sequences(spec, hg.truss.n_channels, rng)
    con = None
    if spec.evolve_contraction:
        con = rng.integers(1, hg.truss.actuator.contraction_levels + 1, size=hg.n_orbits)
    return Gene(half, seq, con)


def _move_keeps_buildable(hg: HalfGraph, full: np.ndarray, o: int, c_new: int) -> bool:
    """Would reassigning orbit o to c_new keep every touched channel connected and non-empty?"""
    cm = hg.channel_mirror
    r, q = hg.reps[o], hg.mates[o]
    c_old = full[r]
    trial = full.copy()
    trial[r] = c_new
    trial[q] = c_new if hg.self_orbit[o] else cm[c_new]
    for c in {int(c_old), int(cm[c_old]), int(c_new), int(cm[c_new])}:
        if len(channel_pieces(hg.truss, trial, c)) != 1:
            return False
    return True


def _boundary_moves(hg: HalfGraph, full: np.ndarray) -> list[tuple[int, int]]:
    """Every (orbit, channel) move of a boundary orbit to a channel one of its beam's
    neighbours has (a self-mirrored orbit only to self-mirrored channels); whether a move
    keeps the map buildable is `_move_keeps_buildable`'s question."""
    moves = []
    for o in range(hg.n_orbits):
        nb = full[hg.neighbours[hg.reps[o]]]
        chans = np.unique(nb[(nb >= 0) & (nb != full[hg.reps[o]])])
        if hg.self_orbit[o]:
            chans = chans[hg.channel_mirror[chans] == chans]
        moves.extend((o, int(c)) for c in chans)
    return moves


def mutate_channels(
    hg: HalfGraph, half: np.ndarray, rng: np.random.Generator, n_moves: int = 1
) -> tuple[np.ndarray, int]:
    """Reassign up to n_moves boundary orbits to a neighbouring channel, keeping the map
    buildable; returns the new half assignment and the number of moves made."""
    half = half.copy()
    made = 0
    for _ in range(n_moves):
        full = hg.expand(half)
        moves = _boundary_moves(hg, full)
        if not moves:
            break
        for i in rng.permutation(len(moves)).tolist():
            o, c = moves[i]
            if _move_keeps_buildable(hg, full, o, c):
                half[o] = c
                made += 1
                break
        else:
            break
    return half, made


def mutate(hg: HalfGraph, gene: Gene, spec: GeneSpec, rng: np.random.Generator) -> Gene:
    """A mutated copy that changes either the channels or one task's sequence, never both.

    Given the channels, task k's objective depends on sequence k alone, so a sequence
    mutation leaves every other objective unchanged and an improving child dominates its
    parent. A channel mutation makes 1..channel_moves buildable moves and keeps the
    sequences; when no move exists it falls back to a sequence mutation. Contraction
    settings (if evolved) step +-1 on one orbit in half of the channel mutations. Never an
    identical copy.
    """
    child = gene.copy()
    moved = 0
    if rng.random() < spec.p_channel_mutation:
        n = int(rng.integers(1, spec.channel_moves + 1))
        child.half, moved = mutate_channels(hg, child.half, rng, n)
        if child.contraction is not None and rng.random() < 0.5:
            o = int(rng.integers(hg.n_orbits))
            levels = hg.truss.actuator.contraction_levels
            child.contraction[o] = np.clip(child.contraction[o] + rng.choice([-1, 1]), 1, levels)
            moved += 1
    if not moved or child.key() == gene.key():  # two moves may undo each other
        K, S, C = child.sequences.shape
        k = int(rng.integers(K))
        pairs = [(a, int(b)) for a, b in enumerate(hg.channel_mirror.tolist()) if b != a]
        seq = child.sequences[k]
        u = rng.random()
        if pairs and u < spec.p_mirror_sequence:
            a, b = pairs[int(rng.integers(len(pairs)))]
            seq[:, b] = seq[:, a]  # channel b now does what its mirror a does
        elif u > 1.0 - spec.p_hold_sequence:
            seq[:] = seq[int(rng.integers(S))]  # one valve state held: a posture
        if np.array_equal(seq, gene.sequences[k]):
            n = min(S * C, 1 + int(rng.poisson(spec.extra_bit_flips)))
            bits = rng.choice(S * C, size=n, replace=False)
            seq.reshape(-1)[bits] ^= True
    return child


def crossover(a: Gene, b: Gene, rng: np.random.Generator) -> Gene:
    """A's channels with each task's sequence taken from A or B (at least one from B)."""
    child = a.copy()
    K = a.sequences.shape[0]
    take = rng.random(K) < 0.5
    take[int(rng.integers(K))] = True
    child.sequences[take] = b.sequences[take]
    return child
