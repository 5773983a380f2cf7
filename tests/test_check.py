"""`truss-codesign check` on the quadruped example and on copies of it with one mistake each:
every mistake a later command would refuse or trip over is one `error:` line naming the part
and exit 1; the settle test and the rigidity rank report what they measured."""

from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from codesign.checks import SAG_LIMIT_FRAC, rigidity
from sim.jsonio import read_json
from sim.truss import truss_from_dict

QUADRUPED = read_json("examples/quadruped.json")


def _check(doc: dict, tmp_path: Path) -> subprocess.CompletedProcess:
    path = tmp_path / "walker.json"
    path.write_text(json.dumps(doc))
    return subprocess.run(
        [sys.executable, "-m", "codesign.cli", "check", str(path)], capture_output=True, text=True
    )


def _errors(r: subprocess.CompletedProcess) -> list[str]:
    return [ln for ln in r.stderr.splitlines() if ln.startswith("error: ")]


def _side_joint(doc: dict) -> int:
    """A joint off the mirror plane (y > 0), in a leg."""
    leg = doc["groups"]["leg_fl"]
    return next(i for i in leg if doc["nodes"][i][1] > 0.01)


def _beam(doc: dict, a: int, b: int) -> int:
    return next(k for k, e in enumerate(doc["beams"]) if sorted(e) == sorted([a, b]))


def test_the_quadruped_passes_and_reports_settle_and_rigidity(tmp_path):
    r = _check(QUADRUPED, tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""  # no warning either
    truss = truss_from_dict(QUADRUPED)
    (settle,) = [ln for ln in r.stdout.splitlines() if ln.startswith("  settle")]
    sag, frac = re.search(r"sag ([.\d]+) m \(([.\d]+) % of", settle).groups()
    assert 0 < float(frac) < 100 * SAG_LIMIT_FRAC and float(sag) > 0
    grounded = re.search(r"on the ground: joints ([\d, ]+)$", settle).group(1)
    assert sorted(int(x) for x in grounded.split(", ")) == sorted(QUADRUPED["groups"]["feet"])
    low = int(re.search(r"lowest non-leg joint (\d+) at", settle).group(1))
    assert low not in truss.leg_nodes
    assert f"rank {3 * truss.n_nodes - 6} = 3V - 6: rigid" in r.stdout


def _off_mirror(doc):
    i = _side_joint(doc)
    x, y, z = doc["nodes"][i]
    j = doc["nodes"].index([x, -y, z])  # its mirror joint, which then has no mirror either
    doc["nodes"][i][0] += 0.01
    return rf"symmetry: .*node ({min(i, j)}) at .* has no mirror node within .*0.0100 m away"


def _unmirrored_beam(doc):
    body = doc["groups"]["body"]
    a = next(i for i in body if doc["nodes"][i][1] > 0.01)
    b = next(
        i
        for i in body
        if doc["nodes"][i][1] < -0.01
        and [a, i] not in doc["beams"]
        and [i, a] not in doc["beams"]
        and abs(doc["nodes"][i][0] - doc["nodes"][a][0]) > 0.1
    )
    doc["beams"].append([a, b])
    doc["passive_beams"].append(len(doc["beams"]) - 1)
    return rf"symmetry: .*beam {len(doc['beams']) - 1} \(nodes {a}-{b}\) has no mirror beam"


def _passive_one_side(doc):
    leg = doc["groups"]["leg_fl"]
    k = _beam(doc, leg[0], leg[1])
    doc["passive_beams"].append(k)
    return rf"symmetry: beam {k} is passive but its mirror beam \d+ is not"


def _active_self_mirrored(doc):
    body = doc["groups"]["body"]
    a, b = next(
        (i, j)
        for i in body
        for j in body
        if doc["nodes"][i][1] > 0.01
        and doc["nodes"][j][1] < -0.01
        and doc["nodes"][i][0] == doc["nodes"][j][0]
    )
    k = _beam(doc, a, b)
    doc["passive_beams"].remove(k)
    assert doc["channels"]["self_mirrored"] == []
    return rf"channels: beams {k} are active and their own mirror .*self-mirrored channel"


def _capital_legs(doc):
    doc["groups"] = {
        (f"L{g[1:]}" if g.startswith("leg") else g): m for g, m in doc["groups"].items()
    }
    return r"groups.Leg_fl: legs are the groups whose name starts with 'leg'"


def _upside_down(doc):
    top = max(p[2] for p in doc["nodes"])
    for p in doc["nodes"]:
        p[2] = round(top - p[2], 6)
    return r"settle: joints [\d, ]+, in no leg group, rest on the ground .*upside down"


def _folds(doc):
    doc["physics"] = {"stiffness_n_per_m": 300.0}  # beams this soft fold under its weight
    return (
        r"settle: the truss collapses under its own weight: sag [.\d]+ m at joint \d+ = "
        rf"[.\d]+ % of the [.\d]+ m height \(limit {100 * SAG_LIMIT_FRAC:g} %\)"
    )


MISTAKES = [
    _off_mirror,
    _unmirrored_beam,
    _passive_one_side,
    _active_self_mirrored,
    _capital_legs,
    _upside_down,
    _folds,
]


@pytest.mark.parametrize("mistake", MISTAKES, ids=[m.__name__.strip("_") for m in MISTAKES])
def test_each_mistake_is_one_error_line_naming_the_part(mistake, tmp_path):
    doc = copy.deepcopy(QUADRUPED)
    pattern = mistake(doc)
    r = _check(doc, tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    errors = _errors(r)
    assert len(errors) == 1, r.stderr
    assert errors[0].startswith(f"error: {tmp_path / 'walker.json'}: ")
    assert re.search(pattern, errors[0]), errors[0]
    assert "Traceback" not in r.stderr


def test_no_leg_group_is_a_warning_not_an_error(tmp_path):
    doc = copy.deepcopy(QUADRUPED)
    doc["groups"] = {g: m for g, m in doc["groups"].items() if not g.startswith("leg")}
    r = _check(doc, tmp_path)
    assert r.returncode == 0, r.stderr
    (warning,) = r.stderr.strip().splitlines()
    assert warning.startswith("warning: ") and "groups: no leg group" in warning


def test_a_mechanism_is_named_by_its_joints(tmp_path):
    """Unbracing each front foot from its second knee leaves both feet hinged on two bars:
    the check names those two joints, and only them."""
    doc = copy.deepcopy(QUADRUPED)
    feet = []
    for leg in ("leg_fl", "leg_fr"):
        _, knee2, foot = doc["groups"][leg]
        k = _beam(doc, knee2, foot)
        del doc["beams"][k]
        doc["passive_beams"] = [b - (b > k) for b in doc["passive_beams"] if b != k]
        doc["center_beam"] -= doc["center_beam"] > k
        feet.append(foot)
    r = _check(doc, tmp_path)
    (warning,) = [ln for ln in r.stderr.splitlines() if ln.startswith("warning: ")]
    n = len(doc["nodes"])
    assert f"rank {3 * n - 8} of 3V - 6 = {3 * n - 6}: a mechanism with 2 degrees" in warning
    named = re.search(r"moving joints ([\d, ]+)$", warning).group(1)
    assert sorted(int(x) for x in named.split(", ")) == sorted(feet)


def test_rigidity_rank_of_a_tetrahedron_and_a_hinged_joint():
    base = {"format": "truss/1", "channels": {"count": 1}, "actuator": {}}
    tet = [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]]
    bars = [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    r = rigidity(truss_from_dict({**base, "nodes": tet, "beams": bars}))
    assert (r.rank, r.dof, r.moving) == (6, 0, [])
    hinged = truss_from_dict(
        {**base, "nodes": [*tet, [0.1, 0.1, 0.1]], "beams": [*bars, [4, 1], [4, 2]]}
    )
    r = rigidity(hinged)
    assert (r.rank, r.dof, r.moving) == (8, 1, [4])
    braced = truss_from_dict(
        {**base, "nodes": [*tet, [0.1, 0.1, 0.1]], "beams": [*bars, [4, 1], [4, 2], [4, 3]]}
    )
    assert rigidity(braced).dof == 0
