"""The truss/1 loader: examples load; every kind of broken file is refused with a message that
names the broken part."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import pytest

from sim.jsonio import FileFormatError, read_json
from sim.truss import load_truss, save_truss, truss_from_dict

SMALL = read_json("examples/small.json")


def broken(**changes):
    d = copy.deepcopy(SMALL)
    for path, value in changes.items():
        target = d
        keys = path.split("__")
        for k in keys[:-1]:
            target = target[int(k)] if k.isdigit() else target[k]
        last = keys[-1]
        if value is KeyError:
            del target[last]
        else:
            target[int(last) if last.isdigit() else last] = value
    return d


CASES = [
    (broken(beams__3=[1, 77]), r"beams\[3\]: node 77 does not exist"),
    (broken(beams__3=[0, 2]), r"beams\[3\]: duplicate of beams\[0\]"),
    (broken(beams__3=[2, 2]), r"beams\[3\]: joins node 2 to itself"),
    (broken(nodes__1=[0.05, 0.0, 0.14]), r"beams\[4\]: zero length"),
    (broken(beams=[[0, 2], [0, 3], [2, 3], [1, 4], [1, 5], [4, 5]]), r"disconnected"),
    (broken(channels__count=9), r"channels.count: 9 is out of range 1..8"),
    (broken(channels__count=0), r"channels.count: 0 is out of range"),
    (broken(channels__mirror_pairs=[[0, 1], [1, 2]]), r"channel 1 already appears.*involution"),
    (broken(channels__self_mirrored=[]), r"channel 2 is neither in mirror_pairs nor self_mirrored"),
    (broken(channels__mirror_pairs=[[0, 3]]), r"channel 3 is out of range 0..2"),
    (broken(passive_beams=[40]), r"passive_beams\[0\]: beam 40 does not exist"),
    (broken(groups__feet=[2, 3, 99]), r"groups.feet\[2\]: node 99 does not exist"),
    (broken(nodes__2=[0.09, 0.09, -0.1]), r"nodes\[2\]: below the ground"),
    (broken(nodes__3=[0.09, "x", 0.0]), r"nodes\[3\]: expected a finite number"),
    (broken(format="truss/9"), r"unsupported version 'truss/9'"),
    (broken(format="truss-channels/1"), r"format is 'truss-channels/1', expected 'truss/1'"),
    (broken(format=KeyError), r"missing 'format' field"),
    (broken(beams=KeyError), r"missing field 'beams'"),
    (broken(front=[0, 0, 1]), r"front: expected a horizontal"),
    (broken(center_beam=50), r"center_beam: beam 50 does not exist"),
    (broken(actuator__extended_length_m=0.15), r"exceeds the actuator's extended length"),
    (broken(physics={"stifness": 1.0}), r"physics.stifness: unknown parameter"),
    (broken(colour="red"), r"unknown field 'colour'"),
]


@pytest.mark.parametrize(("doc", "message"), CASES, ids=[m for _, m in CASES])
def test_broken_truss_is_refused_naming_the_part(doc, message):
    with pytest.raises(FileFormatError, match=message):
        truss_from_dict(doc, where="t.json")


def test_examples_load_and_round_trip(tmp_path):
    for name in ("table", "small"):
        t = load_truss(f"examples/{name}.json")
        save_truss(t, tmp_path / "t.json")
        again = load_truss(tmp_path / "t.json")
        assert again.hash == t.hash
        assert (again.nodes == t.nodes).all()
    table = load_truss("examples/table.json")
    assert (table.n_nodes, table.n_beams, int(table.passive.sum()), table.n_channels) == (
        49,
        150,
        9,
        6,
    )
    assert set(table.groups) >= {"tabletop", "feet", "body", "leg_0", "leg_1", "leg_2", "leg_3"}


def test_hash_changes_with_geometry_not_name():
    a = truss_from_dict(SMALL)
    renamed = truss_from_dict(broken(name="other"))
    moved = truss_from_dict(broken(nodes__0=[0.051, 0.0, 0.14]))
    assert a.hash == renamed.hash != moved.hash


def test_not_json_names_line(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"format": "truss/1",\n "nodes": [}')
    with pytest.raises(FileFormatError, match=r"bad.json: not valid JSON.*line 2"):
        load_truss(p)


def test_check_command_summarises_or_fails_with_one_line(tmp_path):
    ok = subprocess.run(
        [sys.executable, "-m", "codesign.cli", "check", "examples/table.json"],
        capture_output=True,
        text=True,
    )
    assert ok.returncode == 0, ok.stderr
    assert "49 nodes, 150 beams (9 passive), 6 channels" in ok.stdout
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(broken(beams__12=[3, 77])))
    out = subprocess.run(
        [sys.executable, "-m", "codesign.cli", "check", str(bad)], capture_output=True, text=True
    )
    assert out.returncode == 1
    assert out.stderr.strip().splitlines() == [
        f"error: {bad}: beams[12]: node 77 does not exist (the truss has nodes 0..5)"
    ]


def test_atomic_writes_have_normal_permissions(tmp_path):
    import os

    from sim.jsonio import atomic_write_json

    atomic_write_json(tmp_path / "x.json", {"a": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "x.json").stat().st_mode & 0o777 == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]  # no temp file left behind
