"""Goals of a goal-conditioned policy: when a goal counts as reached, how long the walk to it
may take, and how goals are named on a command line and in a waypoints file.

The host (`truss-host run --goal/--goal-file`) and the co-design side's goal task share these,
so a goal is reached, and runs out of time, the same way in training and on the robot. A goal
is a point on the floor in the episode's start frame (`sim.observation`: x along the start
pose's front, y to its left, origin at the start's body centre, the point `travel` measures
from), in metres. The policy observes it in its current body frame (the `goal` field of
`truss-obs/2`).

Waypoints file `truss-goals/1`, the goals of one run, each the goal until it is reached:

    {"format": "truss-goals/1", "waypoints": [[x, y], ...]}
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from sim.errors import SettingError
from sim.jsonio import FileFormatError, check_format, read_json

GOALS_FORMAT = "truss-goals/1"
REACHED_M = 0.15  # a goal is reached when the body centre is within this of it
SLOWEST_WALK_M_PER_MIN = 0.5  # the slowest walk that counts as walking (the forward task's floor)
HALF_TURN_S = 120.0  # 180 degrees at the slowest accepted turn (turn_left: 90 degrees in 60 s)


def time_limit_s(distance_m: float) -> float:
    """Seconds a walk to a goal `distance_m` metres away may take: the walk at the slowest
    accepted pace, 0.5 m/min (120 s per metre), plus a half turn at the slowest accepted turn
    (120 s), for a goal behind the truss. Grows with the distance."""
    d = float(distance_m)
    if not (math.isfinite(d) and d >= 0):
        raise SettingError(f"goal distance {distance_m!r}: give a distance of 0 m or more")
    return HALF_TURN_S + d * 60.0 / SLOWEST_WALK_M_PER_MIN


def goal_status(centre: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (...,) in metres from the body centre (..., 2) to the goal (..., 2), both in
    the start frame, and whether the goal is reached (distance within `REACHED_M`)."""
    d = np.hypot(*np.moveaxis(np.asarray(centre, float) - np.asarray(goal, float), -1, 0))
    return d, d <= REACHED_M


def _point(value: Any) -> np.ndarray | None:
    """A finite (x, y) as a (2,) array, else None."""
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        return None
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return None
    xy = np.array(value, dtype=np.float64)
    return xy if np.isfinite(xy).all() else None


def parse_goal(text: str, where: str = "--goal") -> np.ndarray:
    """`"X,Y"` (metres in the start frame) -> (2,) array; `where` names the option in errors."""
    parts = text.split(",")
    try:
        xy = _point([float(p) for p in parts])
    except ValueError:
        xy = None
    if xy is None:
        raise SettingError(
            f"{where} {text!r}: give the goal as X,Y, two numbers in metres in the start frame "
            "(x forward, y left), e.g. 1.0,-0.5"
        )
    return xy


def load_goal_file(path: str | os.PathLike) -> np.ndarray:
    """The waypoints (N, 2) of a `truss-goals/1` file, in metres in the start frame."""
    doc = read_json(path)
    check_format(doc, GOALS_FORMAT, str(path))
    points = doc.get("waypoints")
    if not isinstance(points, list) or not points:
        raise FileFormatError(f"{path}: 'waypoints' must be a non-empty list of [x, y] points")
    out = []
    for k, value in enumerate(points):
        xy = _point(value)
        if xy is None:
            raise FileFormatError(
                f"{path}: waypoints[{k}] is {value!r}; give [x, y], two finite numbers in metres"
            )
        out.append(xy)
    return np.stack(out)
