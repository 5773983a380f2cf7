"""The waypoints of a goal-conditioned run (`truss-host run --goal/--goal-file`): which one is
the goal, when it is reached, when its time runs out, and the run's account of each.

A run walks its waypoints in order. The walk to one (a leg) starts where the one before was
reached (the first at the start), and may take `sim.goals.time_limit_s` of its distance from
there. A waypoint is reached when the body centre comes within `sim.goals.REACHED_M` of it;
the next one is then the goal. The run ends reached (the last waypoint), timed out (a leg's
time limit ran out) or stopped (the steps ran out first).

Times are control time: steps x control period since the run's start (the twin's clock, the
same at any --speed). Positions are the observed body centre (twin, or plant with --observer
plant) in the start frame: the point `travel` measures (`sim.observation.travel`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.errors import SettingError
from sim.goals import REACHED_M, goal_status, time_limit_s


@dataclass
class Leg:
    """The walk to one waypoint."""

    goal: np.ndarray  # (2,) start frame, m
    started_s: float
    distance_m: float  # from where the leg started
    limit_s: float  # sim.goals.time_limit_s(distance_m)
    closest_m: float
    reached_s: float | None = None


class GoalRun:
    """A run's progress through its waypoints (N, 2), start frame, metres."""

    def __init__(self, waypoints: np.ndarray) -> None:
        w = np.asarray(waypoints, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 2 or len(w) == 0 or not np.isfinite(w).all():
            raise SettingError(f"waypoints: expected (N, 2) finite points, N >= 1, got {w.shape}")
        self.waypoints = w
        self.legs: list[Leg] = []
        self.outcome: str | None = None  # "reached", "timed out" or "stopped"
        self.path: list[np.ndarray] = []  # the centre at every update, start frame
        self.last_s = 0.0

    @property
    def done(self) -> bool:
        return self.outcome is not None

    @property
    def current(self) -> np.ndarray | None:
        """The goal the policy observes: the waypoint under way (None before the first update
        and once the run is done)."""
        return None if self.done or not self.legs else self.legs[-1].goal

    def update(self, t_s: float, centre: np.ndarray) -> None:
        """Account for the body centre (2,) at control time `t_s`. The first call starts the
        first leg; a waypoint reached starts the next leg from here (several in one call when
        they are all within reach), and the last one ends the run reached; a leg whose time
        limit ran out ends it timed out."""
        if self.done:
            return
        c = np.asarray(centre, dtype=np.float64)
        self.path.append(c)
        self.last_s = t_s
        if not self.legs:
            self._begin(t_s, c)
        while True:
            leg = self.legs[-1]
            d, reached = goal_status(c, leg.goal)
            leg.closest_m = min(leg.closest_m, float(d))
            if not reached:
                break
            leg.reached_s = t_s
            if len(self.legs) == len(self.waypoints):
                self.outcome = "reached"
                return
            self._begin(t_s, c)
        if t_s - leg.started_s >= leg.limit_s:
            self.outcome = "timed out"

    def _begin(self, t_s: float, centre: np.ndarray) -> None:
        goal = self.waypoints[len(self.legs)]
        d = float(goal_status(centre, goal)[0])
        self.legs.append(Leg(goal, t_s, d, time_limit_s(d), d))

    def stop(self) -> None:
        """The run's steps ran out: a run not yet done ends stopped."""
        if not self.done:
            self.outcome = "stopped"

    def max_steps(self, period_s: float) -> int:
        """Control steps within which the time limits end the run at the latest: a leg starts
        within `REACHED_M` of the waypoint before it (the first within it of the start), so
        its distance, and its limit, is at most that of the straight line plus `REACHED_M`."""
        total, prev = 0, np.zeros(2)
        for w in self.waypoints:
            limit = time_limit_s(float(np.hypot(*(w - prev))) + REACHED_M)
            total += math.ceil(limit / period_s) + 1
            prev = w
        return total

    def report(self) -> list[str]:
        """The run's closing lines: the outcome, then each waypoint reached or not, the time
        its leg took against its limit, and the closest the centre came."""
        n = len(self.waypoints)
        at = len(self.legs)
        head = {
            "reached": f"goal: reached waypoint {n} of {n}, the last, after {self.last_s:.1f} s",
            "timed out": f"goal: waypoint {at} of {n} not reached within its time limit",
            "stopped": f"goal: the steps ran out on the way to waypoint {at} of {n}",
        }.get(self.outcome or "", f"goal: waypoint {at} of {n} under way")
        lines = [head]
        for k, w in enumerate(self.waypoints):
            where = f"waypoint {k + 1} ({w[0]:+.3f}, {w[1]:+.3f}) m:"
            if k >= len(self.legs):
                lines.append(f"{where} not started")
                continue
            leg = self.legs[k]
            end = self.last_s if leg.reached_s is None else leg.reached_s
            word = "not reached" if leg.reached_s is None else "reached"
            lines.append(
                f"{where} {word} after {end - leg.started_s:.1f} s of {leg.limit_s:.0f} s, "
                f"closest {leg.closest_m:.3f} m (from {leg.distance_m:.3f} m)"
            )
        return lines
