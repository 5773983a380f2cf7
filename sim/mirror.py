"""Mirror maps of a truss (numpy only): the mirror image of every point, joint and beam
through the truss's mirror plane (`Symmetry` in the truss file), checked to be one-to-one
within the file's tolerance. The buildability rules of channel maps (`sim.buildable`), the
GA's half graph (`codesign.half_graph`) and `truss-codesign check` are built on them.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from sim.errors import TrussError
from sim.truss import Truss


class SymmetryError(TrussError, ValueError):
    """The truss says it is mirror-symmetric but its joints or beams do not mirror."""


def reflect(truss: Truss, points: np.ndarray) -> np.ndarray:
    """Mirror images of points (..., 3) through the truss's mirror plane."""
    s = truss.symmetry
    if s is None:
        return np.asarray(points, dtype=np.float64).copy()
    n = np.asarray(s.plane_normal)
    p = np.asarray(points, dtype=np.float64)
    dist = p @ n - s.plane_offset_m
    return p - 2.0 * dist[..., None] * n


def _node_mirror(truss: Truss) -> np.ndarray:
    if truss.symmetry is None:
        return np.arange(truss.n_nodes)
    img = reflect(truss, truss.nodes)
    d = np.linalg.norm(img[:, None, :] - truss.nodes[None, :, :], axis=-1)
    m = d.argmin(axis=1)
    tol = truss.symmetry.tolerance_m
    bad = np.flatnonzero(d[np.arange(truss.n_nodes), m] > tol)
    if len(bad):
        i = int(bad[0])
        raise SymmetryError(
            f"truss {truss.name!r} says it is mirror-symmetric, but node {i} at "
            f"{truss.nodes[i].round(4).tolist()} has no mirror node within {tol:g} m "
            f"(nearest: node {m[i]}, {d[i, m[i]]:.4f} m away)"
        )
    if not (m[m] == np.arange(truss.n_nodes)).all():
        i = int(np.flatnonzero(m[m] != np.arange(truss.n_nodes))[0])
        raise SymmetryError(f"node mirror is not one-to-one around node {i} (tolerance too big?)")
    return m


def _beam_mirror(truss: Truss, nm: np.ndarray) -> np.ndarray:
    key = {(min(a, b), max(a, b)): k for k, (a, b) in enumerate(truss.beams.tolist())}
    out = np.empty(truss.n_beams, dtype=np.int64)
    for k, (a, b) in enumerate(truss.beams.tolist()):
        ma, mb = int(nm[a]), int(nm[b])
        j = key.get((min(ma, mb), max(ma, mb)))
        if j is None:
            raise SymmetryError(
                f"truss {truss.name!r} says it is mirror-symmetric, but beam {k} (nodes {a}-{b}) "
                f"has no mirror beam (nodes {ma}-{mb} are not joined)"
            )
        if truss.passive[k] != truss.passive[j]:
            raise SymmetryError(
                f"beam {k} is {'passive' if truss.passive[k] else 'active'} but "
                f"its mirror beam {j} is not"
            )
        out[k] = j
    return out


@lru_cache(maxsize=32)
def _mirrors(truss: Truss) -> tuple[np.ndarray, np.ndarray]:
    nm = _node_mirror(truss)
    bm = _beam_mirror(truss, nm)
    nm.setflags(write=False)
    bm.setflags(write=False)
    return nm, bm


def node_mirror(truss: Truss) -> np.ndarray:
    """Node -> its mirror node (identity without a mirror plane); raises SymmetryError."""
    return _mirrors(truss)[0]


def beam_mirror(truss: Truss) -> np.ndarray:
    """Beam -> its mirror beam (identity without a mirror plane); raises SymmetryError."""
    return _mirrors(truss)[1]


def mirror_valves(truss: Truss, valves: np.ndarray) -> np.ndarray:
    """The mirror image (..., C) of valve states (..., C): channel c does what channel
    `channel_mirror[c]` did. On a mirror-symmetric truss with a mirror-symmetric channel map
    (every loaded map is one, `sim.buildable`) the mirrored states move the truss as the
    mirror image of the original motion, so a left turn mirrored is a right turn. Refuses a
    truss without a mirror plane."""
    if truss.symmetry is None:
        raise SymmetryError(
            f"truss {truss.name!r} has no mirror plane, so its valve states have no mirror image"
        )
    v = np.asarray(valves)
    if v.shape[-1:] != (truss.n_channels,):
        raise SymmetryError(f"valves: expected (..., {truss.n_channels}), got {v.shape}")
    return v[..., np.asarray(truss.channel_mirror)]
