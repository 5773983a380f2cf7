"""Mirror maps of the example trusses and the buildability rules of channel maps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from codesign.symmetry import half_graph
from sim.symmetry import (
    ChannelMapError,
    SymmetryError,
    beam_mirror,
    channel_problems,
    check_buildable,
    node_mirror,
    reflect,
)
from sim.truss import load_truss, truss_from_dict, truss_to_dict

TABLE = load_truss("examples/table.json")
SMALL = load_truss("examples/small.json")


@pytest.mark.parametrize("truss", [TABLE, SMALL], ids=["table", "small"])
def test_mirror_maps_are_involutions_that_reflect_geometry(truss) -> None:
    nm, bm = node_mirror(truss), beam_mirror(truss)
    assert (nm[nm] == np.arange(truss.n_nodes)).all()
    assert (bm[bm] == np.arange(truss.n_beams)).all()
    assert np.allclose(reflect(truss, truss.nodes)[nm], truss.nodes, atol=2e-4)
    ends = np.sort(nm[truss.beams], axis=1)
    assert (ends == np.sort(truss.beams[bm], axis=1)).all()
    assert (truss.passive[bm] == truss.passive).all()


def test_half_graph_covers_every_active_beam_once() -> None:
    hg = half_graph(TABLE)
    covered = np.concatenate([hg.reps, hg.mates[~hg.self_orbit]])
    assert sorted(covered.tolist()) == np.flatnonzero(~TABLE.passive).tolist()
    side = TABLE.nodes[TABLE.beams[hg.reps]].mean(axis=1)[:, 1]
    assert (side >= -1e-9).all()  # representatives on the plane's positive side (y >= 0)


def test_asymmetric_truss_that_claims_symmetry_is_refused() -> None:
    d = truss_to_dict(SMALL)
    d["nodes"][2][1] += 0.01
    t = truss_from_dict(d)
    with pytest.raises(SymmetryError, match="node 2 .* no mirror node within"):
        node_mirror(t)


def test_truss_without_symmetry_mirrors_to_itself() -> None:
    d = truss_to_dict(SMALL)
    d["symmetry"] = None
    t = truss_from_dict(d)
    assert (beam_mirror(t) == np.arange(t.n_beams)).all()
    hg = half_graph(t)
    assert hg.n_orbits == int((~t.passive).sum()) and hg.self_orbit.all()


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
    with pytest.raises(ChannelMapError, match="channels"):
        check_buildable(SMALL, asym)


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
