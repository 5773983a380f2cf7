"""The buildability rules of channel maps."""

from __future__ import annotations

import dataclasses

import numpy as np

from codesign.half_graph import half_graph
from sim.buildable import channel_problems
from sim.mirror import beam_mirror
from sim.truss import load_truss

TABLE = load_truss("examples/table.json")
SMALL = load_truss("examples/small.json")


def _valid_small() -> np.ndarray:
    """A hand-made buildable map of the small truss (found by the GA's grower, then frozen)."""
    hg = half_graph(SMALL)
    from codesign.gene import grow_channels

    return hg.expand(grow_channels(hg, np.random.default_rng(3)))


def test_channel_problems_name_the_broken_rule() -> None:
    ok = _valid_small()
    assert channel_problems(SMALL, ok) == []
    bad = ok.copy()
    bad[4] = 0  # passive beam given a channel
    assert "passive" in channel_problems(SMALL, bad)[0]
    bad = ok.copy()
    bad[0] = 7
    assert "out of range" in channel_problems(SMALL, bad)[0]
    assert "13 beams" in channel_problems(SMALL, ok[:-1])[0]
    bm = beam_mirror(SMALL)
    e = int(np.flatnonzero((bm != np.arange(SMALL.n_beams)) & ~SMALL.passive)[0])
    asym = ok.copy()
    asym[e] = SMALL.channel_mirror[asym[e]]
    probs = channel_problems(SMALL, asym)
    assert any("mirror beam" in p for p in probs)


def test_disconnected_channel_is_refused() -> None:
    """Two table beams far apart in one channel are two pieces."""
    ch = np.where(TABLE.passive, -1, 5)
    ch[0] = 4  # a lone beam would be fine; give channel 4 a second, far-away beam
    far = int(
        np.flatnonzero(~TABLE.passive & ~np.isin(TABLE.beams, TABLE.beams[0]).any(axis=1))[-1]
    )
    ch[far] = 4
    probs = channel_problems(dataclasses.replace(TABLE, symmetry=None), ch)
    assert any("not one connected piece" in p for p in probs)
