"""The files of a build sheet (`codesign.build_sheet`): `build_sheet.html` (one
self-contained file, `codesign.build_sheet_html`: inline SVG top and side views with beams in
the rerun recordings' channel colours, per-joint port tables, wiring, parts and beams) and
`beams.csv`, `joints.csv`, `wiring.csv`, `parts.csv`. `write_build_sheet` validates the design
(the channel map's truss hash and buildability via `export.design_files`, every joint's air
paths via `codesign.build_sheet.sheet_problems`) before writing any file.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np

from codesign.build_sheet import AirPath, BuildSheet, build_sheet, channel_color
from codesign.build_sheet_html import render_html
from export.design_files import load_design_channels
from sim.jsonio import atomic_write_bytes

FILES = ("build_sheet.html", "beams.csv", "joints.csv", "wiring.csv", "parts.csv")


def _csv(header: list[str], rows: list[list]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue().encode()


def _mm(x: float) -> str:
    return f"{x * 1000.0:.1f}"


def _channel_name(c: int) -> str:
    return "passive" if c < 0 else str(c)


def _path_text(path: AirPath) -> str:
    return "+".join(map(str, path.ports)) + ("+tube" if path.inlet else "")


def beams_csv(sheet: BuildSheet) -> bytes:
    """beam, joint_a, port_a, joint_b, port_b, channel (or passive), build and extended length
    (mm) and, when the design has them, contraction settings."""
    t, cmap = sheet.truss, sheet.channel_map
    header = [
        "beam",
        "joint_a",
        "port_a",
        "joint_b",
        "port_b",
        "channel",
        "build_length_mm",
        "extended_length_mm",
    ]
    if cmap.contraction is not None:
        header.append("contraction")
    rows = []
    for k, (a, b) in enumerate(t.beams.tolist()):
        ext = t.build_lengths[k] if t.passive[k] else t.actuator.extended_length_m
        row = [
            k,
            a,
            int(sheet.beam_ports[k, 0]),
            b,
            int(sheet.beam_ports[k, 1]),
            _channel_name(int(cmap.channels[k])),
            _mm(t.build_lengths[k]),
            _mm(ext),
        ]
        if cmap.contraction is not None:
            row.append("" if t.passive[k] else int(cmap.contraction[k]))
        rows.append(row)
    return _csv(header, rows)


def joints_csv(sheet: BuildSheet) -> bytes:
    """joint, position (mm), groups, port count, the beams and their channels in port order,
    the channels through the joint, air paths (`channel:port+port`, `+tube` at an inlet) and
    the channels whose tube enters there."""
    header = [
        "joint",
        "x_mm",
        "y_mm",
        "z_mm",
        "groups",
        "port_count",
        "port_beams",
        "port_channels",
        "channels",
        "air_paths",
        "inlets",
    ]
    rows = [
        [
            js.index,
            *(_mm(x) for x in js.position),
            " ".join(js.groups),
            len(js.ports),
            " ".join(str(p.beam) for p in js.ports),
            " ".join(_channel_name(p.channel) for p in js.ports),
            " ".join(map(str, js.channels)),
            " ".join(f"{p.channel}:{_path_text(p)}" for p in js.paths),
            " ".join(map(str, js.inlets)),
        ]
        for js in sheet.joints
    ]
    return _csv(header, rows)


def wiring_csv(sheet: BuildSheet) -> bytes:
    """channel, Uno and AVR pin, colour, beam count, inlet joint, tube length (mm) and the
    board position it is measured from."""
    bx, by, bz = (_mm(x) for x in sheet.board)
    rows = [
        [
            v.channel,
            v.uno_pin,
            v.avr_pin,
            channel_color(v.channel),
            v.beams,
            "" if v.inlet_joint is None else v.inlet_joint,
            "" if v.tube_m is None else _mm(v.tube_m),
            bx,
            by,
            bz,
        ]
        for v in sheet.valves
    ]
    return _csv(
        [
            "channel",
            "uno_pin",
            "avr_pin",
            "color",
            "beams",
            "inlet_joint",
            "tube_mm",
            "board_x_mm",
            "board_y_mm",
            "board_z_mm",
        ],
        rows,
    )


def parts_csv(sheet: BuildSheet) -> bytes:
    """part, description, quantity, unit."""
    return _csv(
        ["part", "description", "quantity", "unit"],
        [[p.part, p.description, p.quantity, p.unit] for p in sheet.parts],
    )


def sheet_files(sheet: BuildSheet, source: str = "") -> dict[str, bytes]:
    """The contents of every file of the build sheet, by name (FILES)."""
    return {
        "build_sheet.html": render_html(sheet, source).encode(),
        "beams.csv": beams_csv(sheet),
        "joints.csv": joints_csv(sheet),
        "wiring.csv": wiring_csv(sheet),
        "parts.csv": parts_csv(sheet),
    }


def write_build_sheet(
    design_dir: str | os.PathLike,
    out: str | os.PathLike,
    truss_path: str | None = None,
    board: np.ndarray | None = None,
) -> tuple[BuildSheet, list[Path]]:
    """Validate the design folder's channel map against its truss, build the sheet, render
    every file and only then write them (atomically) into `out`; returns the paths."""
    truss, cmap, _ = load_design_channels(design_dir, truss_path)
    sheet = build_sheet(truss, cmap, board)
    files = sheet_files(sheet, str(design_dir))
    paths = []
    for name in FILES:
        path = Path(out) / name
        atomic_write_bytes(path, files[name])
        paths.append(path)
    return sheet, paths
