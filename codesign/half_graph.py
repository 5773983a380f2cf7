"""The half graph the GA works on: one gene slot per mirror pair of active beams.

Every active beam belongs to an orbit under the mirror: {e, mirror(e)} (two beams) or {e}
(a self-mirrored beam). The half graph keeps one representative per orbit, the beam on the
plane's positive side (or the lower index when both ends straddle the plane). A half-graph
channel assignment `half` (H,) expands to the whole truss by

    full[rep] = half[o],   full[mirror(rep)] = channel_mirror[half[o]],

which is mirror-symmetric by construction; a self-mirrored orbit needs a self-mirrored channel.
Without a mirror plane every beam is its own orbit and `expand` is the identity.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sim.mirror import beam_mirror, node_mirror
from sim.truss import Truss


@dataclass(frozen=True, eq=False)
class HalfGraph:
    """Orbits of active beams, their adjacency through shared joints, and the channel mirror."""

    truss: Truss
    reps: np.ndarray  # (H,) representative beam of every orbit
    mates: np.ndarray  # (H,) its mirror beam (== reps for self-mirrored orbits)
    orbit: np.ndarray  # (E,) orbit of every beam, -1 for passive beams
    is_rep: np.ndarray  # (E,) True where the beam is its orbit's representative
    self_orbit: np.ndarray  # (H,) bool, the orbit is one self-mirrored beam
    neighbours: tuple[np.ndarray, ...]  # per active beam: active beams sharing a joint
    channel_mirror: np.ndarray  # (C,)
    self_channels: np.ndarray  # channels that are their own mirror
    pair_channels: np.ndarray  # channels of mirror pairs, the first of each pair

    @property
    def n_orbits(self) -> int:
        return len(self.reps)

    def expand(self, half: np.ndarray) -> np.ndarray:
        """Full channel map(s) (..., E) from half-graph assignment(s) (..., H); -1 = passive."""
        h = np.asarray(half, dtype=np.int64)
        full = np.full((*h.shape[:-1], self.truss.n_beams), -1, dtype=np.int64)
        full[..., self.reps] = h
        full[..., self.mates] = np.where(self.self_orbit, h, self.channel_mirror[h])
        return full

    def expand_beams(self, per_orbit: np.ndarray, fill: int = 1) -> np.ndarray:
        """Per-beam values (..., E) copied from per-orbit values (..., H) to both mirror beams,
        `fill` on passive beams (used for contraction settings, which mirror unchanged)."""
        v = np.asarray(per_orbit)
        full = np.full((*v.shape[:-1], self.truss.n_beams), fill, dtype=v.dtype)
        full[..., self.reps] = v
        full[..., self.mates] = v
        return full


def _side(truss: Truss, beam: int) -> float:
    s = truss.symmetry
    mid = truss.nodes[truss.beams[beam]].mean(axis=0)
    return float(mid @ np.asarray(s.plane_normal) - s.plane_offset_m) if s else 0.0


@lru_cache(maxsize=32)
def half_graph(truss: Truss) -> HalfGraph:
    """Build (and cache) the half graph of a truss; raises SymmetryError if it does not mirror."""
    node_mirror(truss)
    bm = beam_mirror(truss)
    active = np.flatnonzero(~truss.passive)
    orbit = np.full(truss.n_beams, -1, dtype=np.int64)
    reps: list[int] = []
    mates: list[int] = []
    for e in active.tolist():
        if orbit[e] >= 0:
            continue
        m = int(bm[e])
        r, q = (e, m) if m == e or _side(truss, e) >= _side(truss, m) else (m, e)
        orbit[e] = orbit[m] = len(reps)
        reps.append(r)
        mates.append(q)
    is_rep = np.zeros(truss.n_beams, dtype=bool)
    is_rep[reps] = True
    incident: list[list[int]] = [[] for _ in range(truss.n_nodes)]
    for e in active.tolist():
        for n in truss.beams[e].tolist():
            incident[n].append(e)
    neigh = []
    for e in range(truss.n_beams):
        if truss.passive[e]:
            neigh.append(np.zeros(0, dtype=np.int64))
            continue
        s = {b for n in truss.beams[e].tolist() for b in incident[n]} - {e}
        neigh.append(np.array(sorted(s), dtype=np.int64))
    # Without a mirror plane the channel mirror map means nothing: every channel is free.
    cm = truss.channel_mirror if truss.symmetry is not None else np.arange(truss.n_channels)
    reps_a = np.array(reps, dtype=np.int64)
    mates_a = np.array(mates, dtype=np.int64)
    return HalfGraph(
        truss=truss,
        reps=reps_a,
        mates=mates_a,
        orbit=orbit,
        is_rep=is_rep,
        self_orbit=reps_a == mates_a,
        neighbours=tuple(neigh),
        channel_mirror=cm,
        self_channels=np.flatnonzero(cm == np.arange(len(cm))),
        pair_channels=np.flatnonzero(cm > np.arange(len(cm))),
    )
