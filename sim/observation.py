"""The policy's observation vector and action encoding, shared by training, export and the host.

Why in `sim/`: the observation is a pure function of the simulated state and the truss, like
the task measures, and every layer that needs it may import `sim` (the GA/RL side in
`codesign/`, the ONNX export in `export/`, the host's digital twin in `host/`, which must
never import `codesign/` or torch). One function serves all of them, so the vector a policy
was trained on is, bit for bit, the vector the host feeds it.

Layout `truss-obs/1` (the paper's state s_t = {V', U', absolute parts, valves, progress},
made translation- and yaw-invariant): the body frame has its origin on the floor under the
midpoint of the truss's centre beam, its x axis along the truss's front turned by the centre
beam's yaw (the angle its horizontal direction has turned from the build geometry), z up.

    rel_pos   (V, 3)  joint positions in the body frame, m; z is the height above the floor
                      (the absolute part of the paper's V_t that stays meaningful anywhere)
    rel_vel   (V, 3)  joint velocities in the body frame, m/s; z is the world vertical
    heading   (2,)    cos, sin of the centre beam's yaw since the episode start
    travel    (2,)    centre-beam midpoint displacement since the start, in the start's body
                      frame (forward, left), m
    valves    (C,)    current valve state, 1 = pressurised
    progress  (1,)    elapsed fraction of the episode, 0 at the start, 1 at the end

`heading` and `travel` need the episode's start pose (`start_positions`); they are what lets
a turning or walking policy know how far it has got, which a purely body-frame state cannot.
Rows are flattened in this order, C order within a field. `observation_layout(truss)` gives
the same as data, with offsets, for the ONNX metadata.

Actions: a Discrete(2**C) integer a encodes the valve vector with bit i of a = channel i
(least significant bit = channel 0), as in the paper.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.errors import TrussError
from sim.truss import Truss

OBS_FORMAT = "truss-obs/1"
ACTION_ENCODING = "discrete-bits"
BIT_ORDER = "bit i of the action integer is channel i (least significant bit = channel 0)"


class ObservationError(TrussError, ValueError):
    """Arrays of the wrong shape, or a layout that does not fit the truss."""


def _fields(truss: Truss) -> list[tuple[str, tuple[int, ...], str, str]]:
    v, c = truss.n_nodes, truss.n_channels
    return [
        ("rel_pos", (v, 3), "m", "joint positions in the body frame; z = height above floor"),
        ("rel_vel", (v, 3), "m/s", "joint velocities in the body frame"),
        ("heading", (2,), "1", "cos, sin of the centre beam's yaw since the episode start"),
        ("travel", (2,), "m", "centre displacement since the start in the start's body frame"),
        ("valves", (c,), "1", "current valve state, 1 = pressurised, index = channel"),
        ("progress", (1,), "1", "elapsed fraction of the episode"),
    ]


def observation_size(truss: Truss) -> int:
    """Length D of the observation vector for `truss`."""
    return 6 * truss.n_nodes + 5 + truss.n_channels


def observation_layout(truss: Truss) -> dict[str, Any]:
    """The layout as a JSON-able document: fields with offsets, sizes, shapes and units."""
    fields, offset = [], 0
    for name, shape, units, about in _fields(truss):
        size = int(np.prod(shape))
        fields.append(
            {
                "name": name,
                "offset": offset,
                "size": size,
                "shape": list(shape),
                "units": units,
                "description": about,
            }
        )
        offset += size
    return {
        "format": OBS_FORMAT,
        "size": offset,
        "n_nodes": truss.n_nodes,
        "n_channels": truss.n_channels,
        "center_beam": truss.center_beam,
        "frame": "origin on the floor under the centre beam's midpoint, x = front turned by "
        "the centre beam's yaw, z up",
        "fields": fields,
    }


def check_layout(layout: Any, truss: Truss) -> None:
    """Refuse a layout document that is not `truss-obs/1` for this truss, naming the mismatch."""
    if not isinstance(layout, dict):
        raise ObservationError("observation layout: expected a JSON object")
    if layout.get("format") != OBS_FORMAT:
        raise ObservationError(
            f"observation layout: format {layout.get('format')!r}, this code builds {OBS_FORMAT!r}"
        )
    ours = observation_layout(truss)
    for key in ("size", "n_nodes", "n_channels", "center_beam", "fields"):
        if layout.get(key) != ours[key]:
            raise ObservationError(
                f"observation layout: {key} is {layout.get(key)!r}, the truss needs {ours[key]!r}"
            )


def _center_frame(truss: Truss, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre (B, 2) and yaw (B,) radians of the centre beam against the build geometry."""
    i, j = truss.beams[truss.center_beam]
    a, b = positions[:, i, :2], positions[:, j, :2]
    d = b - a
    d0 = truss.nodes[j, :2] - truss.nodes[i, :2]
    yaw = np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(d0[1], d0[0])
    return 0.5 * (a + b), yaw


def _rotate_xy(xy: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate (B, ..., 2) vectors by `angle` (B,) radians counter-clockwise."""
    c = np.cos(angle).reshape((-1,) + (1,) * (xy.ndim - 2))
    s = np.sin(angle).reshape((-1,) + (1,) * (xy.ndim - 2))
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def build_observation(
    truss: Truss,
    positions: np.ndarray,
    velocities: np.ndarray,
    valves: np.ndarray,
    progress: np.ndarray,
    start_positions: np.ndarray | None = None,
) -> np.ndarray:
    """Observation vectors (B, D) float32 of B trusses (see the module docstring).

    positions, velocities (B, V, 3) world frame; valves (B, C); progress (B,);
    start_positions (B, V, 3) the episode's first pose (None: the current pose is the start).
    """
    pos = np.asarray(positions, dtype=np.float64)
    vel = np.asarray(velocities, dtype=np.float64)
    V, C = truss.n_nodes, truss.n_channels
    if pos.ndim != 3 or pos.shape[1:] != (V, 3):
        raise ObservationError(f"positions: expected (B, {V}, 3), got {pos.shape}")
    B = pos.shape[0]
    if vel.shape != pos.shape:
        raise ObservationError(f"velocities: expected {pos.shape}, got {vel.shape}")
    val = np.asarray(valves)
    if val.shape != (B, C):
        raise ObservationError(f"valves: expected ({B}, {C}), got {val.shape}")
    prog = np.asarray(progress, dtype=np.float64).reshape(-1)
    if prog.shape != (B,):
        raise ObservationError(f"progress: expected ({B},), got {prog.shape}")
    start = pos if start_positions is None else np.asarray(start_positions, dtype=np.float64)
    if start.shape != pos.shape:
        raise ObservationError(f"start_positions: expected {pos.shape}, got {start.shape}")

    center, yaw = _center_frame(truss, pos)
    center0, yaw0 = _center_frame(truss, start)
    front_yaw = np.arctan2(truss.front[1], truss.front[0])
    rel = np.empty_like(pos)
    rel[..., :2] = _rotate_xy(pos[..., :2] - center[:, None, :], -(yaw + front_yaw))
    rel[..., 2] = pos[..., 2]
    rvel = np.empty_like(vel)
    rvel[..., :2] = _rotate_xy(vel[..., :2], -(yaw + front_yaw))
    rvel[..., 2] = vel[..., 2]
    turn = yaw - yaw0
    travel = _rotate_xy((center - center0)[:, None, :], -(yaw0 + front_yaw))[:, 0]
    obs = np.concatenate(
        [
            rel.reshape(B, -1),
            rvel.reshape(B, -1),
            np.cos(turn)[:, None],
            np.sin(turn)[:, None],
            travel,
            val.astype(np.float64),
            prog[:, None],
        ],
        axis=1,
    )
    return obs.astype(np.float32)


def decode_actions(actions: np.ndarray, n_channels: int) -> np.ndarray:
    """Action integers (...,) -> valve bits (..., C) bool; bit i of the integer = channel i."""
    a = np.asarray(actions, dtype=np.int64)
    if (a < 0).any() or (a >= 1 << n_channels).any():
        raise ObservationError(f"actions must be in 0..{(1 << n_channels) - 1}")
    return ((a[..., None] >> np.arange(n_channels)) & 1).astype(bool)


def encode_valves(valves: np.ndarray) -> np.ndarray:
    """Valve bits (..., C) -> action integers (...,) int64; the inverse of `decode_actions`."""
    v = np.asarray(valves, dtype=np.int64)
    return (v << np.arange(v.shape[-1])).sum(axis=-1)
