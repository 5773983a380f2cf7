"""How far a truss went and how far it turned: the one definition of travel and heading.

The tasks (`codesign.tasks`) score trajectories with these numbers and the host
(`truss-host run`/`play`) prints them for the twin and the plant, so a walk reads the same
in the GA, in training and on the emulator. It lives in `sim/` because the host may import
`sim` but never `codesign`.

- The body is the `body` group (all joints when the truss names none): its pose is the
  truss's pose.
- Heading: yaw of the body from a 2-D best-fit (Kabsch) rotation of its joints' (x, y)
  against the first frame, unwrapped over the frames (left turns positive, degrees).
- Travel: displacement of the body's centroid from the first frame to the last, along and
  across the truss's front, where the front is the file's `front` turned by the first
  frame's yaw against the build geometry (forward, left; metres).
"""

from __future__ import annotations

import numpy as np

from sim.truss import Truss


def body_nodes(truss: Truss) -> np.ndarray:
    """Joints whose pose is the truss's pose: the `body` group (all joints if absent)."""
    members = truss.groups.get("body", ())
    if len(members) >= 2:
        return np.array(members, dtype=np.int64)
    return np.arange(truss.n_nodes)


def yaw_deg(ref_xy: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Best-fit planar rotation (degrees, counter-clockwise) taking ref (..., N, 2) to xy."""
    a = ref_xy - ref_xy.mean(axis=-2, keepdims=True)
    b = xy - xy.mean(axis=-2, keepdims=True)
    cross = (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]).sum(axis=-1)
    dot = (a * b).sum(axis=(-1, -2))
    return np.degrees(np.arctan2(cross, dot))


def headings_deg(truss: Truss, positions: np.ndarray) -> np.ndarray:
    """Heading (T, B) of the body in every frame of positions (T, B, V, 3) against frame 0,
    unwrapped over the frames so that a long turn is not folded back."""
    pos = np.asarray(positions, dtype=np.float64)
    body = body_nodes(truss)
    per_frame = yaw_deg(pos[:1, :, body, :2], pos[:, :, body, :2])
    return np.degrees(np.unwrap(np.radians(per_frame), axis=0))


def travel_m(truss: Truss, start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward and left displacement (B,) each of the body's centroid from start to end
    (B, V, 3), along the truss's front as the start pose faces it."""
    start = np.asarray(start, dtype=np.float64)
    end = np.asarray(end, dtype=np.float64)
    body = body_nodes(truss)
    th = np.radians(yaw_deg(truss.nodes[body, :2], start[:, body, :2]))  # (B,)
    fx, fy = truss.front[0], truss.front[1]
    front = np.stack([fx * np.cos(th) - fy * np.sin(th), fx * np.sin(th) + fy * np.cos(th)], -1)
    left = np.stack([-front[:, 1], front[:, 0]], -1)
    disp = end[:, body, :2].mean(axis=1) - start[:, body, :2].mean(axis=1)
    return (disp * front).sum(-1), (disp * left).sum(-1)


def motion(truss: Truss, positions: np.ndarray) -> dict[str, float]:
    """Travel and heading of one truss over its frames (T, V, 3): `forward_m`, `left_m`,
    `heading_deg` (at the last frame) and `max_abs_heading_deg` (over the frames)."""
    pos = np.asarray(positions, dtype=np.float64)[:, None]
    forward, left = travel_m(truss, pos[0], pos[-1])
    headings = headings_deg(truss, pos)[:, 0]
    return {
        "forward_m": float(forward[0]),
        "left_m": float(left[0]),
        "heading_deg": float(headings[-1]),
        "max_abs_heading_deg": float(np.abs(headings).max()),
    }
