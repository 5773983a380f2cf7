"""The build sheet of a design: what a person needs to print, assemble and plumb the truss.

From a truss and its channel map (`channels.json`) it derives

- the ports of every joint, in a stable order around the joint: sorted by the azimuth of the
  beam's direction from the joint in build geometry, measured counterclockwise seen from
  above from the truss's front direction (0 deg = front, 90 deg = left), in [0, 360), then
  by its elevation above the horizontal (lowest first), then by beam number. Angles are
  rounded to 0.1 deg before sorting so that float noise cannot swap two ports; a vertical
  beam has azimuth 0. Ports are numbered from 1;
- the air paths inside every joint: the ports of one channel at a joint are joined (air goes
  from beam to beam of a channel only through their shared joints, the rule
  `sim/buildable.py` checks); ports of different channels are kept apart, and passive beams
  carry no air. A channel with a single port at a joint has that socket sealed, unless the
  joint is the channel's inlet;
- the valve wiring: channel c's valve on the board pin `sim.truss.valve_pins(c)` (D2 for
  channel 0), its tube entering the channel at the inlet joint, the joint of that channel
  nearest the board position (distances to 0.1 mm, the lowest joint number on a tie, so that
  float noise cannot choose between mirror images). The tube length is the straight
  distance from the board position to the inlet joint; a real route needs some slack;
- the parts list: joints by (port count, channel count, tube inlets), active beams by build
  length (to 1 mm, and contraction setting when the design has one), passive beams by
  length, one valve per channel that has beams, and the total tube length.

`codesign.build_sheet_files` renders it as `build_sheet.html` (`codesign.build_sheet_html`)
and four CSV files, and writes them.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass

import numpy as np

from codesign.tasks import body_nodes
from export.design_files import ChannelMap
from sim.errors import TrussError
from sim.rerun_truss import CHANNEL_COLORS, PASSIVE_COLOR
from sim.truss import Truss, valve_pins

ANGLE_DECIMALS = 1  # port-order angles are rounded to 0.1 deg


class BuildSheetError(TrussError, ValueError):
    """A design that cannot be built as its files say; the message names the joint or channel."""


@dataclass(frozen=True)
class Port:
    """One beam socket of a joint: `number` in port order (from 1), the beam, the joint at the
    beam's other end, its channel (-1 passive) and the beam's direction from the joint."""

    number: int
    beam: int
    other: int
    channel: int
    azimuth_deg: float
    elevation_deg: float


@dataclass(frozen=True)
class AirPath:
    """The ports of one channel joined inside a joint; `inlet` when the channel's valve tube
    enters there too."""

    channel: int
    ports: tuple[int, ...]
    inlet: bool

    @property
    def sealed(self) -> bool:
        """A lone socket of its channel with no tube: air only arrives through the beam."""
        return len(self.ports) == 1 and not self.inlet


@dataclass(frozen=True)
class JointSheet:
    """A printed joint: position (m, build geometry), groups, ports and air paths."""

    index: int
    position: tuple[float, float, float]
    groups: tuple[str, ...]
    ports: tuple[Port, ...]
    paths: tuple[AirPath, ...]

    @property
    def channels(self) -> tuple[int, ...]:
        return tuple(p.channel for p in self.paths)

    @property
    def inlets(self) -> tuple[int, ...]:
        """Channels whose valve tube enters at this joint."""
        return tuple(p.channel for p in self.paths if p.inlet)


@dataclass(frozen=True)
class Valve:
    """One channel's valve: board pins, beam count, inlet joint and tube length (None when
    the channel has no beams)."""

    channel: int
    uno_pin: str
    avr_pin: str
    beams: int
    inlet_joint: int | None
    tube_m: float | None


@dataclass(frozen=True)
class Part:
    """One line of the parts list."""

    part: str
    description: str
    quantity: float
    unit: str


@dataclass(frozen=True, eq=False)
class BuildSheet:
    """Everything the build sheet shows, derived from a truss and its channel map."""

    truss: Truss
    channel_map: ChannelMap
    board: np.ndarray  # (3,) m
    joints: tuple[JointSheet, ...]
    beam_ports: np.ndarray  # (E, 2) port number of each beam at beams[:, 0] and beams[:, 1]
    valves: tuple[Valve, ...]
    parts: tuple[Part, ...]


def channel_color(channel: int) -> str:
    """The `#rrggbb` colour of a channel (-1: passive) as the rerun recordings draw it."""
    rgb = PASSIVE_COLOR if channel < 0 else CHANNEL_COLORS[channel % len(CHANNEL_COLORS)]
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


def default_board(truss: Truss) -> np.ndarray:
    """Where the valve board sits unless told: the centre of the body in build geometry."""
    return truss.nodes[body_nodes(truss)].mean(axis=0)


def _directions(truss: Truss, joint: int, others: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (counterclockwise from the front, seen from above) and elevation in degrees of
    the directions from `joint` to `others`, rounded to ANGLE_DECIMALS."""
    d = truss.nodes[others] - truss.nodes[joint]
    front = truss.front
    left = np.cross([0.0, 0.0, 1.0], front)
    along, side = d @ front, d @ left
    horizontal = np.hypot(along, side)
    vertical = horizontal < 1e-9 * np.linalg.norm(d, axis=1)
    az = np.where(vertical, 0.0, np.degrees(np.arctan2(side, along)))
    az = np.round(az % 360.0, ANGLE_DECIMALS) % 360.0
    el = np.round(np.degrees(np.arctan2(d[:, 2], horizontal)), ANGLE_DECIMALS)
    return az, el


def joint_ports(truss: Truss, channels: np.ndarray, joint: int) -> tuple[Port, ...]:
    """The ports of `joint` in port order (azimuth, then elevation, then beam number)."""
    beams = np.flatnonzero((truss.beams == joint).any(axis=1))
    others = np.where(truss.beams[beams, 0] == joint, truss.beams[beams, 1], truss.beams[beams, 0])
    az, el = _directions(truss, joint, others)
    order = sorted(range(len(beams)), key=lambda i: (az[i], el[i], beams[i]))
    return tuple(
        Port(
            n + 1,
            int(beams[i]),
            int(others[i]),
            int(channels[beams[i]]),
            float(az[i]),
            float(el[i]),
        )
        for n, i in enumerate(order)
    )


def build_sheet(truss: Truss, cmap: ChannelMap, board: np.ndarray | None = None) -> BuildSheet:
    """The build sheet of a validated channel map, the valve board at `board` (m; default
    `default_board`). Raises BuildSheetError naming the joint when an air path is wrong."""
    ch = np.asarray(cmap.channels)
    board = default_board(truss) if board is None else np.asarray(board, dtype=np.float64)
    valves = []
    for c in range(truss.n_channels):
        uno, avr = valve_pins(c)
        members = np.unique(truss.beams[ch == c])
        inlet, tube = None, None
        if len(members):
            dist = np.linalg.norm(truss.nodes[members] - board, axis=1)
            k = int(np.argmin(np.round(dist, 4)))  # to 0.1 mm; the lowest joint on a tie
            inlet, tube = int(members[k]), float(dist[k])
        valves.append(Valve(c, uno, avr, int((ch == c).sum()), inlet, tube))
    inlet_of: dict[int, set[int]] = defaultdict(set)
    for v in valves:
        if v.inlet_joint is not None:
            inlet_of[v.inlet_joint].add(v.channel)
    joints = []
    beam_ports = np.zeros((truss.n_beams, 2), dtype=np.int64)
    for j in range(truss.n_nodes):
        ports = joint_ports(truss, ch, j)
        for p in ports:
            beam_ports[p.beam, 0 if truss.beams[p.beam, 0] == j else 1] = p.number
        paths = tuple(
            AirPath(c, tuple(p.number for p in ports if p.channel == c), c in inlet_of[j])
            for c in sorted({p.channel for p in ports if p.channel >= 0})
        )
        groups = tuple(g for g, members in truss.groups.items() if j in members)
        pos = tuple(float(x) for x in truss.nodes[j])
        joints.append(JointSheet(j, pos, groups, ports, paths))
    sheet = BuildSheet(
        truss,
        cmap,
        board,
        tuple(joints),
        beam_ports,
        tuple(valves),
        _parts(truss, cmap, joints, valves),
    )
    problems = sheet_problems(sheet)
    if problems:
        raise BuildSheetError(problems[0])
    return sheet


def sheet_problems(sheet: BuildSheet) -> list[str]:
    """Every way a joint's air paths fail the build: a path that joins two channels or a
    passive beam, an active port on no path or on two, a channel inlet at a joint that channel
    does not reach. Empty for a sheet `build_sheet` made."""
    out = []
    for js in sheet.joints:
        by_number = {p.number: p for p in js.ports}
        seen: Counter[int] = Counter()
        for path in js.paths:
            found = sorted({by_number[n].channel for n in path.ports if n in by_number})
            if found != [path.channel] or any(n not in by_number for n in path.ports):
                out.append(
                    f"joint {js.index}: its air path of channel {path.channel} joins ports "
                    f"{'+'.join(map(str, path.ports))} of channels "
                    f"{', '.join('passive' if c < 0 else str(c) for c in found)}"
                )
            seen.update(path.ports)
        for p in js.ports:
            if p.channel >= 0 and seen[p.number] != 1:
                out.append(
                    f"joint {js.index}: port {p.number} (beam {p.beam}, channel "
                    f"{p.channel}) is on {seen[p.number]} air paths, not one"
                )
    for v in sheet.valves:
        if v.inlet_joint is not None:
            js = sheet.joints[v.inlet_joint]
            if v.channel not in js.inlets:
                out.append(
                    f"channel {v.channel}: its inlet joint {v.inlet_joint} has no path "
                    "of that channel for the tube"
                )
    return out


def _parts(truss: Truss, cmap: ChannelMap, joints: list[JointSheet], valves: list[Valve]) -> tuple:
    parts = []
    kinds = Counter((len(js.ports), len(js.paths), len(js.inlets)) for js in joints)
    for (n_ports, n_ch, n_in), count in sorted(kinds.items()):
        inlets = f", {n_in} tube inlet{'s' * (n_in > 1)}" if n_in else ""
        parts.append(
            Part(
                "joint", f"{n_ports} ports, {n_ch} channel{'s' * (n_ch != 1)}{inlets}", count, "pcs"
            )
        )
    mm = np.floor(truss.build_lengths * 1000.0 + 0.5).astype(int)  # half a mm rounds up
    con = cmap.contraction
    active = Counter(
        (int(mm[k]), None if con is None else int(con[k])) for k in np.flatnonzero(~truss.passive)
    )
    ext = round(truss.actuator.extended_length_m * 1000.0)
    for (length, setting), count in sorted(
        active.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0)
    ):
        stop = "" if setting is None else f", contraction setting {setting}"
        parts.append(
            Part("active beam", f"{length} mm built, extends to {ext} mm{stop}", count, "pcs")
        )
    for length, count in sorted(Counter(int(mm[k]) for k in np.flatnonzero(truss.passive)).items()):
        parts.append(Part("passive beam", f"{length} mm", count, "pcs"))
    used = [v for v in valves if v.tube_m is not None]
    parts.append(Part("valve", "normally closed 3/2-way, one per channel", len(used), "pcs"))
    tube = sum(v.tube_m for v in used) * 1000.0
    parts.append(
        Part("tube", "valve to inlet joint, straight distances (add slack)", round(tube), "mm")
    )
    return tuple(parts)
