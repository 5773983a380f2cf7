"""rerun logging of trusses: joints as points, beams as lines coloured by channel, pressurised
beams drawn bright and thick, vented ones dim and thin, passive beams grey. Also reads a
recording back (`summarize_rrd`) so tests can check what a run logged."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr

from sim.engine import Trajectory
from sim.truss import Truss

# One colour per channel (up to 8 valves), RGB.
CHANNEL_COLORS = np.array(
    [
        [230, 25, 75],
        [60, 180, 75],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
    ],
    dtype=np.uint8,
)
PASSIVE_COLOR = np.array([150, 150, 150], dtype=np.uint8)


def open_recording(application_id: str, path: str | os.PathLike | None = None, spawn: bool = False):
    """A recording stream writing to `path` (an .rrd file) or to a spawned viewer."""
    rec = rr.RecordingStream(application_id)
    if spawn:
        rec.spawn()
    elif path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path))
    return rec


def beam_style(
    truss: Truss, channels: np.ndarray, valves: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Colours (E, 3) and radii (E,) of the beams: bright and thick when their channel is
    pressurised, a darker shade and thin when vented, grey for passive beams."""
    ch = np.where(truss.passive, 0, np.asarray(channels))
    on = np.asarray(valves, dtype=bool)[ch] & ~truss.passive
    base = CHANNEL_COLORS[ch % len(CHANNEL_COLORS)].astype(np.float64)
    colors = np.where(on[:, None], base, base * 0.45)
    colors[truss.passive] = PASSIVE_COLOR
    radii = np.where(on, 0.006, 0.003)
    radii[truss.passive] = 0.002
    return colors.astype(np.uint8), radii


def log_truss(
    rec,
    entity: str,
    truss: Truss,
    positions: np.ndarray,
    channels: np.ndarray,
    valves: np.ndarray,
) -> None:
    """Log one frame of a truss under `entity`: `entity/joints` and `entity/beams`."""
    pos = np.asarray(positions, dtype=np.float32)
    colors, radii = beam_style(truss, channels, valves)
    strips = np.stack([pos[truss.beams[:, 0]], pos[truss.beams[:, 1]]], axis=1)
    rec.log(f"{entity}/beams", rr.LineStrips3D(strips, colors=colors, radii=radii))
    rec.log(f"{entity}/joints", rr.Points3D(pos, radii=0.008, colors=[230, 230, 230]))


def log_ground(rec, size: float = 2.0) -> None:
    """A static square grid on z = 0, so the viewer shows where the floor is."""
    ticks = np.linspace(-size, size, 9)
    lines = [[[t, -size, 0.0], [t, size, 0.0]] for t in ticks]
    lines += [[[-size, t, 0.0], [size, t, 0.0]] for t in ticks]
    rec.log("world/ground", rr.LineStrips3D(lines, colors=[90, 90, 90], radii=0.001), static=True)


def log_trajectory(
    rec,
    truss: Truss,
    traj: Trajectory,
    channels: np.ndarray,
    design: int = 0,
    entity: str = "truss",
    timeline: str = "sim_time",
    time_offset: float = 0.0,
) -> None:
    """Log design `design` of a recorded rollout, one frame per recorded time, with the valve
    mask as a scalar series under `entity/valve_mask`."""
    ch = np.asarray(channels)
    ch = ch[design] if ch.ndim == 2 else ch
    weights = 1 << np.arange(truss.n_channels)
    for t, pos, valves in zip(
        traj.times, traj.positions[:, design], traj.valves[:, design], strict=True
    ):
        rec.set_time(timeline, duration=float(t + time_offset))
        log_truss(rec, entity, truss, pos, ch, valves)
        rec.log(f"{entity}/valve_mask", rr.Scalars(float(np.dot(valves, weights))))


def summarize_rrd(path: str | os.PathLike) -> dict[str, dict]:
    """What a recording holds: entity path -> {"rows", "components", "timelines"}."""
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    for chunk in RrdReader(str(path)).stream():
        e = out.setdefault(chunk.entity_path, {"rows": 0, "components": set(), "timelines": set()})
        e["rows"] += chunk.num_rows
        names = chunk.to_record_batch().schema.names
        e["components"].update(n for n in names if ":" in n)
        e["timelines"].update(chunk.timeline_names)
    return out


def read_points(
    path: str | os.PathLike, entity: str, timeline: str
) -> tuple[np.ndarray, np.ndarray]:
    """Points3D positions logged at `entity`, ordered by `timeline`: (T,) index values (seconds
    for duration timelines, the integer for sequences) and (T, N, 3) positions."""
    from rerun.chunk import RrdReader

    want = "/" + entity.strip("/")
    index, frames = [], []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != want or timeline not in chunk.timeline_names:
            continue
        rb = chunk.to_record_batch()
        if "Points3D:positions" not in rb.schema.names:
            continue
        for t, pts in zip(
            rb.column(timeline).to_pylist(),
            rb.column("Points3D:positions").to_pylist(),
            strict=True,
        ):
            if pts is None:
                continue
            index.append(t.total_seconds() if hasattr(t, "total_seconds") else float(t))
            frames.append(np.asarray(pts, dtype=np.float64))
    if not frames:
        raise ValueError(f"{path}: no Points3D at {want!r} on timeline {timeline!r}")
    order = np.argsort(index, kind="stable")
    return np.asarray(index)[order], np.stack(frames)[order]
