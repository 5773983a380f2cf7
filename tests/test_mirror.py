"""Mirror maps of the example trusses and the half graph built on them."""

from __future__ import annotations

import numpy as np
import pytest

from codesign.half_graph import half_graph
from sim.mirror import SymmetryError, beam_mirror, node_mirror, reflect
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


def test_mirrored_valves_swap_each_channel_with_its_mirror() -> None:
    from sim.mirror import mirror_valves

    rows = np.array([[1, 0, 0, 1, 1, 0], [0, 1, 1, 1, 0, 1]], dtype=bool)
    got = mirror_valves(TABLE, rows)
    cm = TABLE.channel_mirror
    assert cm.tolist() == [1, 0, 3, 2, 4, 5]
    assert got.tolist() == [[0, 1, 1, 0, 1, 0], [1, 0, 1, 1, 0, 1]]
    np.testing.assert_array_equal(mirror_valves(TABLE, got), rows)
    flat = truss_from_dict({**truss_to_dict(SMALL), "symmetry": None})
    with pytest.raises(SymmetryError, match="no mirror plane"):
        mirror_valves(flat, rows[:, :3])
    with pytest.raises(SymmetryError, match="valves"):
        mirror_valves(TABLE, rows[:, :3])
