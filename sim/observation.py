"""The policy's observation vector and action encoding, shared by training, export and the host.

Why in `sim/`: the observation is a pure function of the simulated state and the truss, like
the task measures, and every layer that needs it may import `sim` (the GA/RL side in
`codesign/`, the ONNX export in `export/`, the host's digital twin in `host/`, which must
never import `codesign/` or torch). One function serves all of them, so the vector a policy
was trained on is, bit for bit, the vector the host feeds it.

Layout `truss-obs/2` (the paper's state s_t = {V', U', absolute parts, valves, progress},
made translation- and yaw-invariant, and for a goal-conditioned policy the goal): the body
frame has its origin on the floor under the midpoint of the truss's centre beam (the body
centre), its x axis along the truss's front turned by the centre beam's yaw (the angle its
horizontal direction has turned from the build geometry), z up. The start frame is the body
frame of the episode's first pose.

    rel_pos   (V, 3)  joint positions in the body frame, m; z is the height above the floor
                      (the absolute part of the paper's V_t that stays meaningful anywhere)
    rel_vel   (V, 3)  joint velocities in the body frame, m/s; z is the world vertical
    heading   (2,)    cos, sin of the centre beam's yaw since the episode start
    travel    (2,)    centre-beam midpoint displacement since the start, in the start's body
                      frame (forward, left), m
    valves    (C,)    current valve state, 1 = pressurised
    progress  (1,)    elapsed fraction of the episode, 0 at the start, 1 at the end
    goal      (2,)    only for a policy that takes a goal: the goal point in the current body
                      frame (forward, left), m

`heading` and `travel` need the episode's start pose (`start_positions`); they are what lets
a turning or walking policy know how far it has got, which a purely body-frame state cannot.
The goal is given in the start frame (x along the start pose's front, y to its left, origin at
the start's body centre: the frame `travel` is measured in) and observed in the current body
frame: goal_body = R(-turn) @ (goal_start - travel), turn = the yaw since the start.
Rows are flattened in this order, C order within a field. `observation_layout(truss, goal)`
gives the same as data, with offsets, for the ONNX metadata.

`truss-obs/1` is the same layout without the goal field; `check_layout` still reads it (the
policies exported before the goal field), `observation_layout` writes `truss-obs/2`.

Actions: a Discrete(2**C) integer a encodes the valve vector with bit i of a = channel i
(least significant bit = channel 0), as in the paper.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.errors import TrussError
from sim.truss import Truss

OBS_FORMAT = "truss-obs/2"
OBS_FORMATS_READ = ("truss-obs/1", OBS_FORMAT)  # /1: the same fields, never a goal
ACTION_ENCODING = "discrete-bits"
BIT_ORDER = "bit i of the action integer is channel i (least significant bit = channel 0)"


class ObservationError(TrussError, ValueError):
    """Arrays of the wrong shape, or a layout that does not fit the truss."""


def _fields(truss: Truss, goal: bool) -> list[tuple[str, tuple[int, ...], str, str]]:
    v, c = truss.n_nodes, truss.n_channels
    fields = [
        ("rel_pos", (v, 3), "m", "joint positions in the body frame; z = height above floor"),
        ("rel_vel", (v, 3), "m/s", "joint velocities in the body frame"),
        ("heading", (2,), "1", "cos, sin of the centre beam's yaw since the episode start"),
        ("travel", (2,), "m", "centre displacement since the start in the start's body frame"),
        ("valves", (c,), "1", "current valve state, 1 = pressurised, index = channel"),
        ("progress", (1,), "1", "elapsed fraction of the episode"),
    ]
    if goal:
        fields.append(("goal", (2,), "m", "goal point in the current body frame (forward, left)"))
    return fields


def observation_size(truss: Truss, goal: bool = False) -> int:
    """Length D of the observation vector for `truss`, with the goal field when `goal`."""
    return 6 * truss.n_nodes + 5 + truss.n_channels + (2 if goal else 0)


def observation_layout(truss: Truss, goal: bool = False) -> dict[str, Any]:
    """The layout as a JSON-able document: fields with offsets, sizes, shapes and units; the
    `goal` field last when `goal`."""
    fields, offset = [], 0
    for name, shape, units, about in _fields(truss, goal):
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


def check_layout(layout: Any, truss: Truss) -> bool:
    """Whether a layout document (`truss-obs/1` or `/2`) for this truss has the goal field;
    refuses, naming the mismatch, one of another format or that does not fit the truss."""
    if not isinstance(layout, dict):
        raise ObservationError("observation layout: expected a JSON object")
    fmt = layout.get("format")
    if fmt not in OBS_FORMATS_READ:
        raise ObservationError(
            f"observation layout: format {fmt!r}, this code reads {' or '.join(OBS_FORMATS_READ)}"
        )
    fields = layout.get("fields")
    goal = isinstance(fields, list) and any(
        isinstance(f, dict) and f.get("name") == "goal" for f in fields
    )
    if goal and fmt != OBS_FORMAT:
        raise ObservationError(f"observation layout: {fmt} has no goal field, this one has")
    ours = observation_layout(truss, goal)
    for key in ("size", "n_nodes", "n_channels", "center_beam", "fields"):
        if layout.get(key) != ours[key]:
            raise ObservationError(
                f"observation layout: {key} is {layout.get(key)!r}, the truss needs {ours[key]!r}"
            )
    return goal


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


def _poses(
    truss: Truss, positions: np.ndarray, start_positions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Checked (B, V, 3) float64 arrays of the current and the start poses."""
    pos = np.asarray(positions, dtype=np.float64)
    V = truss.n_nodes
    if pos.ndim != 3 or pos.shape[1:] != (V, 3):
        raise ObservationError(f"positions: expected (B, {V}, 3), got {pos.shape}")
    start = np.asarray(start_positions, dtype=np.float64)
    if start.shape != pos.shape:
        raise ObservationError(f"start_positions: expected {pos.shape}, got {start.shape}")
    return pos, start


def travel(truss: Truss, positions: np.ndarray, start_positions: np.ndarray) -> np.ndarray:
    """The body centre of poses (B, V, 3) in the start frame of `start_positions` (B, V, 3):
    (B, 2) metres along the start's front and to its left (the `travel` field)."""
    pos, start = _poses(truss, positions, start_positions)
    center, _ = _center_frame(truss, pos)
    center0, yaw0 = _center_frame(truss, start)
    front_yaw = np.arctan2(truss.front[1], truss.front[0])
    return _rotate_xy((center - center0)[:, None, :], -(yaw0 + front_yaw))[:, 0]


def start_frame_to_world(
    truss: Truss, points: np.ndarray, start_positions: np.ndarray
) -> np.ndarray:
    """World (x, y) (B, N, 2) of points (B, N, 2) given in the start frame of
    `start_positions` (B, V, 3): the inverse of `travel`, for drawing goals."""
    start = np.asarray(start_positions, dtype=np.float64)
    xy = np.asarray(points, dtype=np.float64)
    if start.ndim != 3 or xy.ndim != 3 or xy.shape[0] != start.shape[0] or xy.shape[2] != 2:
        raise ObservationError(
            f"points: expected ({start.shape[0]}, N, 2) for starts {start.shape}, got {xy.shape}"
        )
    center0, yaw0 = _center_frame(truss, start)
    front_yaw = np.arctan2(truss.front[1], truss.front[0])
    return center0[:, None, :] + _rotate_xy(xy, yaw0 + front_yaw)


def build_observation(
    truss: Truss,
    positions: np.ndarray,
    velocities: np.ndarray,
    valves: np.ndarray,
    progress: np.ndarray,
    start_positions: np.ndarray | None = None,
    goal: np.ndarray | None = None,
) -> np.ndarray:
    """Observation vectors (B, D) float32 of B trusses (see the module docstring).

    positions, velocities (B, V, 3) world frame; valves (B, C); progress (B,);
    start_positions (B, V, 3) the episode's first pose (None: the current pose is the start);
    goal (B, 2) the goal point in the start frame, for a policy that takes one (None: the
    observation has no goal field).
    """
    pos, start = _poses(truss, positions, positions if start_positions is None else start_positions)
    vel = np.asarray(velocities, dtype=np.float64)
    C = truss.n_channels
    B = pos.shape[0]
    if vel.shape != pos.shape:
        raise ObservationError(f"velocities: expected {pos.shape}, got {vel.shape}")
    val = np.asarray(valves)
    if val.shape != (B, C):
        raise ObservationError(f"valves: expected ({B}, {C}), got {val.shape}")
    prog = np.asarray(progress, dtype=np.float64).reshape(-1)
    if prog.shape != (B,):
        raise ObservationError(f"progress: expected ({B},), got {prog.shape}")
    g = None if goal is None else np.asarray(goal, dtype=np.float64)
    if g is not None and g.shape != (B, 2):
        raise ObservationError(f"goal: expected ({B}, 2), got {g.shape}")

    center, yaw = _center_frame(truss, pos)
    _, yaw0 = _center_frame(truss, start)
    front_yaw = np.arctan2(truss.front[1], truss.front[0])
    rel = np.empty_like(pos)
    rel[..., :2] = _rotate_xy(pos[..., :2] - center[:, None, :], -(yaw + front_yaw))
    rel[..., 2] = pos[..., 2]
    rvel = np.empty_like(vel)
    rvel[..., :2] = _rotate_xy(vel[..., :2], -(yaw + front_yaw))
    rvel[..., 2] = vel[..., 2]
    turn = yaw - yaw0
    moved = travel(truss, pos, start)
    goal_body = [] if g is None else [_rotate_xy((g - moved)[:, None, :], -turn)[:, 0]]
    obs = np.concatenate(
        [
            rel.reshape(B, -1),
            rvel.reshape(B, -1),
            np.cos(turn)[:, None],
            np.sin(turn)[:, None],
            moved,
            val.astype(np.float64),
            prog[:, None],
            *goal_body,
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
