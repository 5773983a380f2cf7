"""The truss file format (`truss/1`): geometry, beams, groups, actuators, channels, symmetry.

A truss file is JSON:

    {"format": "truss/1", "name": "table",
     "nodes": [[x, y, z], ...],                metres, build (fully vented) geometry
     "beams": [[i, j], ...],                   node indices
     "passive_beams": [k, ...],                beams that never change length
     "groups": {"tabletop": [...], "feet": [...], "body": [...], "leg_0": [...], ...},
     "front": [1, 0, 0],                        horizontal direction the truss calls forward
     "center_beam": k,                          beam whose frame is the truss's body frame
     "actuator": {"extended_length_m": 0.245, "contraction_per_level_m": 0.024,
                  "contraction_levels": 4, "speed_m_per_s": 0.024},
     "control": {"step_seconds": 3.0},          default duration of one valve step
     "channels": {"count": 6, "mirror_pairs": [[0, 1], [2, 3]], "self_mirrored": [4, 5]},
     "symmetry": {"plane_normal": [0, 1, 0], "plane_offset_m": 0.0, "tolerance_m": 0.0002},
     "physics": {...}}                          optional overrides of sim.physics.Physics

Groups whose name starts with `leg` (lower case; `Leg_0` is refused as a likely typo) are the
legs: only their joints may touch the ground.
`symmetry` may be null for an asymmetric truss. `load_truss` validates everything and raises
TrussFormatError naming the file and the broken part (`beams[12]: node 77 does not exist`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from sim.jsonio import FileFormatError, atomic_write_json, canonical_hash, check_format, read_json

TRUSS_FORMAT = "truss/1"
MAX_CHANNELS = 8  # one valve per channel on the board's D2..D9


def valve_pins(channel: int) -> tuple[str, str]:
    """The Uno pin and the AVR port pin that switch `channel`'s valve: channel c on D(2 + c),
    which is PD2..PD7 for channels 0..5 and PB0, PB1 for 6, 7 (firmware/README.md, Wiring)."""
    if not 0 <= channel < MAX_CHANNELS:
        raise ValueError(f"channel {channel}: the board has valves 0..{MAX_CHANNELS - 1}")
    avr = f"PD{2 + channel}" if channel < 6 else f"PB{channel - 6}"
    return f"D{2 + channel}", avr


class TrussFormatError(FileFormatError):
    """A truss file or truss dict is invalid."""


@dataclass(frozen=True)
class Actuator:
    """Telescopic air beam: vented it sits at its contracted length, pressurised it extends."""

    extended_length_m: float = 0.245
    contraction_per_level_m: float = 0.024
    contraction_levels: int = 4
    speed_m_per_s: float = 0.024


@dataclass(frozen=True)
class Symmetry:
    """Mirror plane n . x = offset (n a unit vector) with a matching tolerance in metres."""

    plane_normal: tuple[float, float, float]
    plane_offset_m: float = 0.0
    tolerance_m: float = 2e-4


@dataclass(frozen=True, eq=False)
class Truss:
    """A validated truss. Arrays are read-only; build one with `load_truss` or `truss_from_dict`."""

    name: str
    nodes: np.ndarray  # (V, 3) float64, metres
    beams: np.ndarray  # (E, 2) int64
    passive: np.ndarray  # (E,) bool
    groups: dict[str, tuple[int, ...]]
    front: np.ndarray  # (3,) unit, horizontal
    center_beam: int
    actuator: Actuator
    step_seconds: float
    n_channels: int
    mirror_pairs: tuple[tuple[int, int], ...]
    self_mirrored: tuple[int, ...]
    symmetry: Symmetry | None
    physics: dict[str, float] = field(default_factory=dict)
    about: str = ""

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    @property
    def n_beams(self) -> int:
        return len(self.beams)

    @cached_property
    def build_lengths(self) -> np.ndarray:
        """Beam lengths of the build geometry (m)."""
        return np.linalg.norm(self.nodes[self.beams[:, 1]] - self.nodes[self.beams[:, 0]], axis=1)

    @cached_property
    def channel_mirror(self) -> np.ndarray:
        """Channel -> its mirrored channel (an involution)."""
        m = np.arange(self.n_channels)
        for a, b in self.mirror_pairs:
            m[a], m[b] = b, a
        return m

    @cached_property
    def leg_nodes(self) -> np.ndarray:
        """Joints that belong to a leg group: the only ones allowed to touch the ground."""
        ids = [n for g, members in self.groups.items() if g.startswith("leg") for n in members]
        return np.array(sorted(set(ids)), dtype=np.int64)

    @cached_property
    def hash(self) -> str:
        """Hash of everything that defines the truss physically (not its name or prose)."""
        d = truss_to_dict(self)
        for k in ("name", "about"):
            d.pop(k, None)
        return canonical_hash(d)

    def group(self, name: str) -> np.ndarray:
        """Node indices of a named group, with an error listing the groups when it is unknown."""
        if name not in self.groups:
            raise KeyError(
                f"truss {self.name!r} has no group {name!r} (has: {', '.join(self.groups)})"
            )
        return np.array(self.groups[name], dtype=np.int64)


def _fail(where: str, msg: str) -> None:
    raise TrussFormatError(f"{where}: {msg}")


def _int(v: Any, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        _fail(where, f"expected an integer, got {v!r}")
    return v


def _num(v: Any, where: str, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        _fail(where, f"expected a finite number, got {v!r}")
    if positive and v <= 0:
        _fail(where, f"must be positive, got {v!r}")
    return float(v)


def _list(v: Any, where: str) -> list:
    if not isinstance(v, list):
        _fail(where, f"expected a list, got {type(v).__name__}")
    return v


def _node_ref(v: Any, n_nodes: int, where: str) -> int:
    i = _int(v, where)
    if not 0 <= i < n_nodes:
        _fail(where, f"node {i} does not exist (the truss has nodes 0..{n_nodes - 1})")
    return i


def _connected(n_nodes: int, beams: np.ndarray) -> np.ndarray:
    """Component label of every node (union-find over the beams)."""
    parent = np.arange(n_nodes)

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in beams:
        ra, rb = root(int(a)), root(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    return np.array([root(i) for i in range(n_nodes)])


def truss_from_dict(d: Any, where: str = "truss") -> Truss:
    """Validate a truss document and build a Truss; errors name `where` and the broken part."""
    check_format(d, TRUSS_FORMAT, where)
    known = {
        "format",
        "name",
        "about",
        "nodes",
        "beams",
        "passive_beams",
        "groups",
        "front",
        "center_beam",
        "actuator",
        "control",
        "channels",
        "symmetry",
        "physics",
    }
    for k in d:
        if k not in known:
            _fail(where, f"unknown field {k!r}")
    for k in ("nodes", "beams", "channels", "actuator"):
        if k not in d:
            _fail(where, f"missing field {k!r}")

    nodes_raw = _list(d["nodes"], f"{where}: nodes")
    if len(nodes_raw) < 2:
        _fail(where, "nodes: a truss needs at least 2 nodes")
    nodes = np.zeros((len(nodes_raw), 3))
    for i, p in enumerate(nodes_raw):
        if not isinstance(p, list) or len(p) != 3:
            _fail(where, f"nodes[{i}]: expected [x, y, z] in metres, got {p!r}")
        nodes[i] = [_num(c, f"{where}: nodes[{i}]") for c in p]
    if nodes[:, 2].min() < -1e-9:
        i = int(nodes[:, 2].argmin())
        _fail(where, f"nodes[{i}]: below the ground (z = {nodes[i, 2]:.4f} m)")
    nv = len(nodes)

    beams_raw = _list(d["beams"], f"{where}: beams")
    if not beams_raw:
        _fail(where, "beams: a truss needs at least one beam")
    beams = np.zeros((len(beams_raw), 2), dtype=np.int64)
    seen: dict[tuple[int, int], int] = {}
    for k, b in enumerate(beams_raw):
        if not isinstance(b, list) or len(b) != 2:
            _fail(where, f"beams[{k}]: expected [i, j], got {b!r}")
        i, j = (_node_ref(x, nv, f"{where}: beams[{k}]") for x in b)
        if i == j:
            _fail(where, f"beams[{k}]: joins node {i} to itself")
        key = (min(i, j), max(i, j))
        if key in seen:
            _fail(where, f"beams[{k}]: duplicate of beams[{seen[key]}] (nodes {i}-{j})")
        seen[key] = k
        beams[k] = (i, j)
    lengths = np.linalg.norm(nodes[beams[:, 1]] - nodes[beams[:, 0]], axis=1)
    for k in np.flatnonzero(lengths < 1e-6):
        _fail(where, f"beams[{k}]: zero length (nodes {beams[k, 0]} and {beams[k, 1]} coincide)")
    unused = np.setdiff1d(np.arange(nv), beams.ravel())
    if len(unused):
        _fail(where, f"nodes[{unused[0]}]: not joined to any beam")
    comp = _connected(nv, beams)
    if len(set(comp.tolist())) > 1:
        lone = int(np.flatnonzero(comp != comp[0])[0])
        _fail(where, f"beams: the truss is disconnected (node {lone} is not connected to node 0)")

    ne = len(beams)
    passive = np.zeros(ne, dtype=bool)
    for n, k in enumerate(_list(d.get("passive_beams", []), f"{where}: passive_beams")):
        k = _int(k, f"{where}: passive_beams[{n}]")
        if not 0 <= k < ne:
            _fail(where, f"passive_beams[{n}]: beam {k} does not exist (beams 0..{ne - 1})")
        passive[k] = True
    if passive.all():
        _fail(where, "passive_beams: every beam is passive, nothing can move")

    a = d["actuator"]
    if not isinstance(a, dict):
        _fail(where, "actuator: expected an object")
    act = Actuator(
        extended_length_m=_num(
            a.get("extended_length_m", Actuator.extended_length_m),
            f"{where}: actuator.extended_length_m",
            positive=True,
        ),
        contraction_per_level_m=_num(
            a.get("contraction_per_level_m", Actuator.contraction_per_level_m),
            f"{where}: actuator.contraction_per_level_m",
            positive=True,
        ),
        contraction_levels=_int(
            a.get("contraction_levels", Actuator.contraction_levels),
            f"{where}: actuator.contraction_levels",
        ),
        speed_m_per_s=_num(
            a.get("speed_m_per_s", Actuator.speed_m_per_s),
            f"{where}: actuator.speed_m_per_s",
            positive=True,
        ),
    )
    if act.contraction_levels < 1:
        _fail(where, "actuator.contraction_levels: must be at least 1")
    too_long = np.flatnonzero(~passive & (lengths > act.extended_length_m + 1e-9))
    if len(too_long):
        k = int(too_long[0])
        _fail(
            where,
            f"beams[{k}]: build length {lengths[k]:.4f} m exceeds the actuator's extended "
            f"length {act.extended_length_m} m",
        )

    control = d.get("control", {})
    if not isinstance(control, dict):
        _fail(where, "control: expected an object")
    step_seconds = _num(control.get("step_seconds", 3.0), f"{where}: control.step_seconds", True)

    ch = d["channels"]
    if not isinstance(ch, dict) or "count" not in ch:
        _fail(where, "channels: expected an object with 'count'")
    nc = _int(ch["count"], f"{where}: channels.count")
    if not 1 <= nc <= MAX_CHANNELS:
        _fail(
            where, f"channels.count: {nc} is out of range 1..{MAX_CHANNELS} (one valve per channel)"
        )
    pairs: list[tuple[int, int]] = []
    selfm: list[int] = []
    owner: dict[int, str] = {}

    def claim(c: Any, label: str) -> int:
        c = _int(c, f"{where}: {label}")
        if not 0 <= c < nc:
            _fail(where, f"{label}: channel {c} is out of range 0..{nc - 1}")
        if c in owner:
            _fail(
                where,
                f"{label}: channel {c} already appears in {owner[c]}; the mirror map must "
                "be an involution (each channel mirrored exactly once)",
            )
        owner[c] = label
        return c

    for n, p in enumerate(_list(ch.get("mirror_pairs", []), f"{where}: channels.mirror_pairs")):
        if not isinstance(p, list) or len(p) != 2:
            _fail(where, f"channels.mirror_pairs[{n}]: expected [a, b], got {p!r}")
        pa = claim(p[0], f"channels.mirror_pairs[{n}]")
        pb = claim(p[1], f"channels.mirror_pairs[{n}]")
        pairs.append((pa, pb))
    for n, c in enumerate(_list(ch.get("self_mirrored", []), f"{where}: channels.self_mirrored")):
        selfm.append(claim(c, f"channels.self_mirrored[{n}]"))
    if (pairs or selfm) and len(owner) != nc:
        missing = sorted(set(range(nc)) - set(owner))
        _fail(where, f"channels: channel {missing[0]} is neither in mirror_pairs nor self_mirrored")
    if not pairs and not selfm:
        selfm = list(range(nc))

    groups: dict[str, tuple[int, ...]] = {}
    graw = d.get("groups", {})
    if not isinstance(graw, dict):
        _fail(where, "groups: expected an object of name -> node list")
    for g, members in graw.items():
        ids = [
            _node_ref(x, nv, f"{where}: groups.{g}[{n}]")
            for n, x in enumerate(_list(members, f"{where}: groups.{g}"))
        ]
        if not ids:
            _fail(where, f"groups.{g}: empty group")
        if g[:3].lower() == "leg" and not g.startswith("leg"):
            _fail(
                where,
                f"groups.{g}: legs are the groups whose name starts with 'leg' in lower "
                f"case; as written this is no leg (name it {'leg' + g[3:]!r})",
            )
        groups[g] = tuple(ids)

    front = np.array(
        [_num(c, f"{where}: front") for c in _list(d.get("front", [1, 0, 0]), f"{where}: front")]
    )
    if front.shape != (3,) or abs(front[2]) > 1e-9 or np.linalg.norm(front) < 1e-9:
        _fail(where, f"front: expected a horizontal [x, y, 0] direction, got {front.tolist()}")
    front = front / np.linalg.norm(front)

    center = _int(d.get("center_beam", 0), f"{where}: center_beam")
    if not 0 <= center < ne:
        _fail(where, f"center_beam: beam {center} does not exist (beams 0..{ne - 1})")
    cdir = nodes[beams[center, 1]] - nodes[beams[center, 0]]
    if np.linalg.norm(cdir[:2]) < 1e-3 * np.linalg.norm(cdir):
        _fail(where, f"center_beam: beam {center} is vertical, it cannot define a heading")

    sym = None
    s = d.get("symmetry")
    if s is not None:
        if not isinstance(s, dict) or "plane_normal" not in s:
            _fail(where, "symmetry: expected an object with 'plane_normal' (or null)")
        n_ = np.array([_num(c, f"{where}: symmetry.plane_normal") for c in s["plane_normal"]])
        if n_.shape != (3,) or np.linalg.norm(n_) < 1e-9:
            _fail(where, "symmetry.plane_normal: expected a non-zero [x, y, z]")
        n_ = n_ / np.linalg.norm(n_)
        sym = Symmetry(
            plane_normal=tuple(float(c) for c in n_),
            plane_offset_m=_num(s.get("plane_offset_m", 0.0), f"{where}: symmetry.plane_offset_m"),
            tolerance_m=_num(s.get("tolerance_m", 2e-4), f"{where}: symmetry.tolerance_m", True),
        )

    physics = d.get("physics", {})
    if not isinstance(physics, dict):
        _fail(where, "physics: expected an object of parameter overrides")
    from sim.physics import Physics  # local: physics imports nothing from here at module level

    for k, v in physics.items():
        if k not in Physics.__dataclass_fields__:
            _fail(
                where,
                f"physics.{k}: unknown parameter (known: {', '.join(Physics.names())})",
            )
        _num(v, f"{where}: physics.{k}")

    def ro(a: np.ndarray) -> np.ndarray:
        a.setflags(write=False)
        return a

    name = d.get("name", "truss")
    if not isinstance(name, str):
        _fail(where, "name: expected a string")
    return Truss(
        name=name,
        nodes=ro(nodes),
        beams=ro(beams),
        passive=ro(passive),
        groups=groups,
        front=ro(front),
        center_beam=center,
        actuator=act,
        step_seconds=step_seconds,
        n_channels=nc,
        mirror_pairs=tuple(pairs),
        self_mirrored=tuple(selfm),
        symmetry=sym,
        physics={k: float(v) for k, v in physics.items()},
        about=str(d.get("about", "")),
    )


def truss_to_dict(t: Truss) -> dict:
    """The JSON document of a truss (inverse of truss_from_dict)."""
    return {
        "format": TRUSS_FORMAT,
        "name": t.name,
        "about": t.about,
        "nodes": t.nodes.tolist(),
        "beams": t.beams.tolist(),
        "passive_beams": np.flatnonzero(t.passive).tolist(),
        "groups": {g: list(m) for g, m in t.groups.items()},
        "front": t.front.tolist(),
        "center_beam": t.center_beam,
        "actuator": {
            "extended_length_m": t.actuator.extended_length_m,
            "contraction_per_level_m": t.actuator.contraction_per_level_m,
            "contraction_levels": t.actuator.contraction_levels,
            "speed_m_per_s": t.actuator.speed_m_per_s,
        },
        "control": {"step_seconds": t.step_seconds},
        "channels": {
            "count": t.n_channels,
            "mirror_pairs": [list(p) for p in t.mirror_pairs],
            "self_mirrored": list(t.self_mirrored),
        },
        "symmetry": None
        if t.symmetry is None
        else {
            "plane_normal": list(t.symmetry.plane_normal),
            "plane_offset_m": t.symmetry.plane_offset_m,
            "tolerance_m": t.symmetry.tolerance_m,
        },
        "physics": dict(t.physics),
    }


def load_truss(path: str | os.PathLike) -> Truss:
    """Read and validate a truss file."""
    return truss_from_dict(read_json(path), where=str(path))


def save_truss(t: Truss, path: str | os.PathLike) -> None:
    """Write a truss file atomically."""
    atomic_write_json(path, truss_to_dict(t))
