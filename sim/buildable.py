"""The buildability rules of a channel map (numpy only).

A channel map gives every beam an air channel (-1 for passive beams, which carry no air). It
is buildable when

- connected: the beams of each channel form one connected piece through shared joints
  (air reaches a beam only through a joint of another beam of its channel); an unused
  channel is allowed here (its valve does nothing), the GA itself never empties one;
- mirror-symmetric (when the truss has a mirror plane, `sim.mirror`): beam e in channel c
  implies its mirror beam in channel `channel_mirror[c]`. A self-mirrored beam (lying in the
  plane, or crossing it with mirrored ends) is its own mirror, so it can only be in a
  self-mirrored channel, and a channel of a mirror pair never holds a beam together with that
  beam's mirror.

These rules live in `sim` so the file loaders in `export/` and the host can check a map
without importing the co-design package.
"""

from __future__ import annotations

import numpy as np

from sim.mirror import beam_mirror
from sim.truss import Truss


def channel_pieces(truss: Truss, channels: np.ndarray, channel: int) -> list[np.ndarray]:
    """Connected pieces (lists of beam indices) of one channel's beams through shared joints."""
    beams = np.flatnonzero(np.asarray(channels) == channel)
    if len(beams) == 0:
        return []
    parent = {int(n): int(n) for n in np.unique(truss.beams[beams])}

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in truss.beams[beams].tolist():
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    label = np.array([root(int(truss.beams[k, 0])) for k in beams])
    return [beams[label == r] for r in np.unique(label)]


def channel_problems(truss: Truss, channels: np.ndarray) -> list[str]:
    """Every reason the channel map (E,) is not buildable; empty when it is."""
    ch = np.asarray(channels)
    if ch.shape != (truss.n_beams,):
        return [
            f"expected a channel for each of the {truss.n_beams} beams, got {ch.shape[0]}"
            if ch.ndim == 1
            else f"expected shape ({truss.n_beams},), got {ch.shape}"
        ]
    if not np.issubdtype(ch.dtype, np.integer):
        return ["channels must be integers"]
    out: list[str] = []
    for k in np.flatnonzero(truss.passive & (ch != -1)):
        out.append(f"beam {k} is passive (no actuator) and must have channel -1, not {ch[k]}")
    act = ~truss.passive
    for k in np.flatnonzero(act & ((ch < 0) | (ch >= truss.n_channels))):
        out.append(f"beam {k}: channel {ch[k]} is out of range 0..{truss.n_channels - 1}")
    if out:
        return out
    for c in range(truss.n_channels):
        pieces = channel_pieces(truss, ch, c)
        if len(pieces) > 1:
            sizes = ", ".join(
                f"beams {p[:4].tolist()}{'...' if len(p) > 4 else ''}" for p in pieces
            )
            out.append(
                f"channel {c}: its beams are not one connected piece "
                f"({len(pieces)} pieces: {sizes})"
            )
    if truss.symmetry is not None:
        bm = beam_mirror(truss)
        cm = truss.channel_mirror
        for k in np.flatnonzero(act):
            j = bm[k]
            if ch[j] != cm[ch[k]]:
                out.append(
                    f"beam {k} is in channel {ch[k]}, so its mirror beam {j} must be in channel "
                    f"{cm[ch[k]]} (the mirror of channel {ch[k]}), not {ch[j]}"
                )
                break
    return out
