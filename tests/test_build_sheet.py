"""`truss-codesign build-sheet`: every fact of the sheet checked against channels.json and the
truss file read here on their own, the refusals (a cut channel, another truss, a bad board
position) leave no files, and the page is self-contained with one SVG line per beam."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections import defaultdict
from html.parser import HTMLParser
from pathlib import Path

import pytest

from sim.rerun_truss import CHANNEL_COLORS, PASSIVE_COLOR

DESIGN = Path("examples/table_design")
TRUSS_DOC = json.loads(Path("examples/table.json").read_text())
CHANNELS = json.loads((DESIGN / "channels.json").read_text())["channels"]
NODES = TRUSS_DOC["nodes"]
BEAMS = TRUSS_DOC["beams"]
N_CHANNELS = TRUSS_DOC["channels"]["count"]
FILES = ("build_sheet.html", "beams.csv", "joints.csv", "wiring.csv", "parts.csv")
SVG = "{http://www.w3.org/2000/svg}"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "codesign.cli", "build-sheet", *args], capture_output=True, text=True
    )


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _color(channel: int) -> str:
    rgb = PASSIVE_COLOR if channel < 0 else CHANNEL_COLORS[channel % len(CHANNEL_COLORS)]
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


class _PortRows(HTMLParser):
    """The rows of the joint port tables: (joint, port, beam, channel) from their attributes."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, int, int, int]] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "tr" and "data-joint" in a and "data-port" in a:
            self.rows.append(
                tuple(int(a[k]) for k in ("data-joint", "data-port", "data-beam", "data-channel"))
            )


def _direction(joint: int, other: int) -> tuple[float, float]:
    """Azimuth (counterclockwise from the front seen from above) and elevation in degrees."""
    fx, fy = TRUSS_DOC["front"][:2]
    d = [NODES[other][i] - NODES[joint][i] for i in range(3)]
    along, side = d[0] * fx + d[1] * fy, -d[0] * fy + d[1] * fx
    horizontal = math.hypot(along, side)
    az = math.degrees(math.atan2(side, along)) % 360.0 if horizontal > 1e-9 else 0.0
    return az, math.degrees(math.atan2(d[2], horizontal))


@pytest.fixture(scope="module")
def sheet(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sheet")
    res = _run(str(DESIGN), "--out", str(out))
    assert res.returncode == 0, res.stderr
    for name in FILES:
        assert f"wrote {out / name}" in res.stdout
    return out


def test_every_active_beam_is_in_one_port_table_at_each_end(sheet: Path) -> None:
    parser = _PortRows()
    parser.feed((sheet / "build_sheet.html").read_text())
    at: dict[int, list[tuple[int, int]]] = defaultdict(list)
    for joint, _, beam, channel in parser.rows:
        at[beam].append((joint, channel))
    assert len(at) == len(BEAMS) == 150
    for k, (a, b) in enumerate(BEAMS):
        assert sorted(at[k]) == sorted([(a, CHANNELS[k]), (b, CHANNELS[k])]), k
    tables = {j for j, *_ in parser.rows}
    assert tables == set(range(len(NODES))) and len(tables) == 49


def test_ports_go_around_the_joint_and_paths_join_one_channel(sheet: Path) -> None:
    joints = _rows(sheet / "joints.csv")
    assert [int(r["joint"]) for r in joints] == list(range(len(NODES)))
    for r in joints:
        j = int(r["joint"])
        beams = [int(b) for b in r["port_beams"].split()]
        assert sorted(beams) == [k for k, e in enumerate(BEAMS) if j in e], j
        others = [BEAMS[k][1] if BEAMS[k][0] == j else BEAMS[k][0] for k in beams]
        keys = [tuple(round(x, 1) for x in _direction(j, o)) for o in others]
        assert keys == sorted(keys), f"joint {j}: ports not in azimuth, elevation order"
        port_channel = {n + 1: CHANNELS[k] for n, k in enumerate(beams)}
        joined: list[int] = []
        seen_channels = []
        for path in r["air_paths"].split():
            c, ports = path.split(":")
            numbers = [int(p) for p in ports.split("+") if p != "tube"]
            assert {port_channel[n] for n in numbers} == {int(c)}, (j, path)
            assert numbers == [n for n, ch in port_channel.items() if ch == int(c)], (j, path)
            joined += numbers
            seen_channels.append(int(c))
        assert len(seen_channels) == len(set(seen_channels)), j
        assert sorted(joined) == [n for n, ch in port_channel.items() if ch >= 0], j
        assert sorted(seen_channels) == sorted({c for c in port_channel.values() if c >= 0})


def _check_wiring(sheet: Path, board: list[float]) -> None:
    wiring = _rows(sheet / "wiring.csv")
    assert [int(r["channel"]) for r in wiring] == list(range(N_CHANNELS))
    joints = {int(r["joint"]): r for r in _rows(sheet / "joints.csv")}
    for r in wiring:
        c = int(r["channel"])
        assert r["uno_pin"] == f"D{2 + c}" and r["color"] == _color(c)
        assert int(r["beams"]) == CHANNELS.count(c)
        members = sorted({j for k, e in enumerate(BEAMS) if CHANNELS[k] == c for j in e})
        dist = {j: math.dist(NODES[j], board) for j in members}
        nearest = min(members, key=lambda j: (round(dist[j], 4), j))  # to 0.1 mm, then number
        assert int(r["inlet_joint"]) == nearest, c
        assert float(r["tube_mm"]) == pytest.approx(dist[nearest] * 1000, abs=0.051)
        assert str(c) in joints[nearest]["inlets"].split()
        assert any(
            p.startswith(f"{c}:") and p.endswith("+tube")
            for p in joints[nearest]["air_paths"].split()
        )
    tubes = [p for r in joints.values() for p in r["air_paths"].split() if p.endswith("+tube")]
    assert len(tubes) == N_CHANNELS  # each channel's tube enters once
    assert wiring[0]["uno_pin"] == "D2"


def test_wiring_covers_every_channel_once_from_the_body_centre(sheet: Path) -> None:
    body = TRUSS_DOC["groups"]["body"]
    centre = [sum(NODES[j][i] for j in body) / len(body) for i in range(3)]
    _check_wiring(sheet, centre)


def test_board_position_moves_the_inlets(tmp_path: Path) -> None:
    board = [0.3, -0.3, 0.0]
    res = _run(str(DESIGN), "--out", str(tmp_path), "--board", ",".join(map(str, board)))
    assert res.returncode == 0, res.stderr
    _check_wiring(tmp_path, board)


def test_parts_and_beams_add_up(sheet: Path) -> None:
    parts = _rows(sheet / "parts.csv")
    count = defaultdict(float)
    for p in parts:
        count[p["part"]] += float(p["quantity"])
    passive = set(TRUSS_DOC["passive_beams"])
    assert count["joint"] == len(NODES) == 49
    assert count["active beam"] + count["passive beam"] == len(BEAMS) == 150
    assert count["passive beam"] == len(passive)
    assert count["valve"] == len({c for c in CHANNELS if c >= 0})
    wiring_mm = sum(float(r["tube_mm"]) for r in _rows(sheet / "wiring.csv"))
    assert count["tube"] == pytest.approx(wiring_mm, abs=1.0)
    joints = _rows(sheet / "joints.csv")
    by_kind = defaultdict(int)
    for r in joints:
        n_in = len(r["inlets"].split())
        by_kind[(int(r["port_count"]), len(r["channels"].split()), n_in)] += 1
    for (ports, channels, inlets), n in by_kind.items():
        desc = f"{ports} ports, {channels} channel{'s' * (channels != 1)}"
        desc += f", {inlets} tube inlet{'s' * (inlets > 1)}" if inlets else ""
        assert [float(p["quantity"]) for p in parts if p["description"] == desc] == [n], desc
    beams = _rows(sheet / "beams.csv")
    assert "contraction" not in beams[0]  # the design has no contraction settings
    ext = TRUSS_DOC["actuator"]["extended_length_m"] * 1000
    for k, r in enumerate(beams):
        a, b = BEAMS[k]
        assert (int(r["beam"]), int(r["joint_a"]), int(r["joint_b"])) == (k, a, b)
        assert r["channel"] == ("passive" if k in passive else str(CHANNELS[k]))
        length = math.dist(NODES[a], NODES[b]) * 1000
        assert float(r["build_length_mm"]) == pytest.approx(length, abs=0.051)
        assert float(r["extended_length_mm"]) == pytest.approx(
            length if k in passive else ext, abs=0.051
        )


def test_the_page_is_self_contained_with_one_svg_line_per_beam(sheet: Path) -> None:
    page = (sheet / "build_sheet.html").read_text()
    assert not re.search(r"<(script|link|img|iframe)\b|\b(src|href)\s*=|url\(", page)
    assert set(re.findall(r"https?://[^\s\"'<>]+", page)) == {"http://www.w3.org/2000/svg"}
    views = re.findall(r"<svg\b.*?</svg>", page, flags=re.S)
    assert len(views) == 2
    for text in views:
        svg = ET.fromstring(text)
        lines = list(svg.iter(f"{SVG}line"))
        assert sorted(int(e.get("data-beam")) for e in lines) == list(range(len(BEAMS)))
        for e in lines:
            k = int(e.get("data-beam"))
            assert e.get("stroke") == _color(CHANNELS[k]), k


def test_contraction_settings_are_listed(tmp_path: Path) -> None:
    doc = json.loads((DESIGN / "channels.json").read_text())
    doc["contraction"] = [1 + k % 3 for k in range(len(BEAMS))]
    design = tmp_path / "design"
    design.mkdir()
    (design / "channels.json").write_text(json.dumps(doc))
    res = _run(str(design), "--out", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr
    beams = _rows(tmp_path / "out" / "beams.csv")
    passive = set(TRUSS_DOC["passive_beams"])
    assert [r["contraction"] for r in beams] == [
        "" if k in passive else str(doc["contraction"][k]) for k in range(len(BEAMS))
    ]
    settings = {
        int(m)
        for p in _rows(tmp_path / "out" / "parts.csv")
        for m in re.findall(r"contraction setting (\d+)", p["description"])
    }
    assert settings == {doc["contraction"][k] for k in range(len(BEAMS)) if k not in passive}


def _pieces(channels: list[int], c: int) -> int:
    """Connected pieces of channel c's beams through shared joints (union-find)."""
    parent: dict[int, int] = {}

    def root(a: int) -> int:
        parent.setdefault(a, a)
        while parent[a] != a:
            a = parent[a]
        return a

    for k, (a, b) in enumerate(BEAMS):
        if channels[k] == c:
            parent[root(a)] = root(b)
    return len({root(j) for j in list(parent)})


def _cut_channel() -> tuple[list[int], int]:
    """The table design with one beam moved to a neighbouring channel so that its own channel
    falls in two pieces while the neighbour's stays one."""
    for k, (a, b) in enumerate(BEAMS):
        c = CHANNELS[k]
        if c < 0:
            continue
        for d in sorted({CHANNELS[m] for m, e in enumerate(BEAMS) if {a, b} & set(e)} - {c, -1}):
            cut = list(CHANNELS)
            cut[k] = d
            if _pieces(cut, c) > 1 and _pieces(cut, d) == 1:
                return cut, c
    raise AssertionError("no beam whose move cuts its channel")


def test_a_cut_channel_is_one_error_line_and_no_files(tmp_path: Path) -> None:
    cut, c = _cut_channel()
    doc = json.loads((DESIGN / "channels.json").read_text())
    doc["channels"] = cut
    design = tmp_path / "design"
    design.mkdir()
    (design / "channels.json").write_text(json.dumps(doc))
    out = tmp_path / "out"
    res = _run(str(design), "--out", str(out))
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert f"channel {c}:" in lines[0] and "not one connected piece" in lines[0]
    assert not out.exists()
    assert res.stdout == ""


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--truss", "examples/small.json"], "made for another truss"),
        (["--board", "1,2"], "--board: expected X,Y,Z"),
        (["--board", "a,b,c"], "--board: expected X,Y,Z"),
    ],
)
def test_refusals_write_nothing(tmp_path: Path, args: list[str], message: str) -> None:
    out = tmp_path / "out"
    res = _run(str(DESIGN), "--out", str(out), *args)
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], res.stderr
    assert not out.exists()


def test_a_path_joining_two_channels_is_named_by_its_joint() -> None:
    from codesign.build_sheet import AirPath, build_sheet, sheet_problems
    from export.design_files import load_channels
    from sim.truss import load_truss

    truss = load_truss("examples/table.json")
    sheet = build_sheet(truss, load_channels(DESIGN / "channels.json", truss))
    assert sheet_problems(sheet) == []
    j = next(js for js in sheet.joints if len(js.paths) >= 2)
    first, second = j.paths[:2]
    merged = AirPath(first.channel, tuple(sorted(first.ports + second.ports)), first.inlet)
    bad = dataclasses.replace(j, paths=(merged, *j.paths[2:]))
    joints = tuple(bad if js.index == j.index else js for js in sheet.joints)
    problems = sheet_problems(dataclasses.replace(sheet, joints=joints))
    assert problems and problems[0].startswith(f"joint {j.index}: ")
    assert f"channels {first.channel}, {second.channel}" in problems[0]
