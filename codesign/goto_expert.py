"""The goto expert: the GA's forward and turn_left sequences, and turn_left mirrored (a right
turn), chained towards the goal. The warm start of `truss-codesign train --task goto`
distils it into the policy (`codesign.goto_training`).

- Gaits. forward, turn_left, and turn_right = turn_left with every channel doing what its
  mirror channel did (`sim.mirror.mirror_valves`): on a mirror-symmetric truss with a
  mirror-symmetric channel map (every loaded map is one) that is the mirror image of the
  left turn, so it turns right at the same rate (tests/test_goto.py measures it).
- Cycle. A gait is played once through, one sequence row per control step, then every valve
  is vented for one step before the next gait starts: every gait then starts from about the
  vented pose, as the GA evolved each sequence from the vented standing pose. On the table
  the forward sequence looped without it walks 0.92 m/min in its later cycles (0.29 in the
  slowest of evaluate's worlds), with it 1.27 m/min (0.85) (`python -m bench.goto_expert`).
- Choice. At each vented step the expert picks the next gait by the goal's bearing in the
  body frame: forward when it is within `FORWARD_CONE_DEG` of straight ahead, else the turn
  towards it. The cone is wide because a turn cycle turns about 40 degrees and moves the
  body centre too, so near the goal a narrow cone turns back and forth: on 128 goals of
  `bench.goto_expert`'s seed, 40 degrees reaches 97.7 % (mean 93 s), 50 98.4 % (100 s), 60
  and 70 all of them (111 s, 124 s); 60 is the narrowest that missed none.
- What it reads. The expert's action is a function of the observation alone: the goal field
  and the valve state, which says where in its cycle the truss is, because the rows of each
  gait are different valve states and none is the vented one (`goto_gaits` refuses a design
  where two rows of one gait coincide). A state that two gaits share is continued in the
  gait the goal's bearing picks when that gait holds it, else in the first gait (forward,
  turn_left, turn_right) that does. So the student policy can do exactly what the expert
  does; the expert knows the cycle phase only as the valves tell it. Any other valve state
  (a stray) is answered by venting, from where a gait starts again.
- It plays one row per control step, so it needs the control period to be the sequences'
  step (`expert_period`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from codesign.design_folder import Design
from sim.errors import SettingError
from sim.mirror import mirror_valves
from sim.observation import encode_valves, observation_layout
from sim.truss import Truss

FORWARD_CONE_DEG = 60.0  # forward while the goal's bearing is within this of straight ahead
GAITS = ("forward", "turn_left", "turn_right")  # turn_right: turn_left mirrored


@dataclass(frozen=True)
class Gaits:
    """The expert's gaits: `rows[g]` (R_g, C) bool valve rows of gait `GAITS[g]`, each held
    for one control step of `step_seconds`."""

    rows: tuple[np.ndarray, ...]
    step_seconds: float


def goto_gaits(design: Design) -> Gaits:
    """forward, turn_left and the mirrored turn_left of a design (module docstring); refuses,
    naming the cause, a truss without a mirror plane, sequences of different steps, and rows
    of one gait the valves cannot tell apart."""
    truss = design.truss
    where = design.folder / "sequences.json"
    if truss.symmetry is None:
        raise SettingError(
            f"goto needs a mirror-symmetric truss (its right turn is the mirrored left turn); "
            f"truss {truss.name!r} has no mirror plane"
        )
    fwd, left = design.sequence("forward"), design.sequence("turn_left")
    if abs(fwd.step_seconds - left.step_seconds) > 1e-9:
        raise SettingError(
            f"{where}: forward steps {fwd.step_seconds:g} s and turn_left {left.step_seconds:g} s; "
            "goto chains them one row per control step, so they need the same step"
        )
    rows = (
        np.asarray(fwd.pattern, dtype=bool),
        np.asarray(left.pattern, dtype=bool),
        mirror_valves(truss, np.asarray(left.pattern, dtype=bool)),
    )
    for g, pattern in zip(GAITS, rows, strict=True):
        seen: dict[int, str] = {0: "the vented state"}
        for r, code in enumerate(encode_valves(pattern).tolist()):
            name = f"{g} row {r}"
            if code in seen:
                raise SettingError(
                    f"{where}: {name} is the same valve state as {seen[code]}, so a policy "
                    "cannot tell from the valves where in its gait it is; goto needs the rows "
                    "of each of forward, turn_left and mirrored turn_left distinct and not "
                    "vented"
                )
            seen[code] = name
    return Gaits(rows, fwd.step_seconds)


def expert_period(gaits: Gaits, period: float | None) -> float:
    """The control period of a goto run: the gaits' step (`period` None), refusing another."""
    if period is None:
        return gaits.step_seconds
    if abs(period - gaits.step_seconds) > 1e-9:
        raise SettingError(
            f"goto: control period {period:g} s; the goto expert plays one sequence row per "
            f"control step, so the period is the sequences' step, {gaits.step_seconds:g} s"
        )
    return float(period)


class GotoExpert:
    """The expert as a controller: observations (B, D) of `truss-obs/2` with the goal field
    -> actions (B,) (module docstring)."""

    def __init__(self, truss: Truss, gaits: Gaits, cone_deg: float = FORWARD_CONE_DEG) -> None:
        fields = {f["name"]: f for f in observation_layout(truss, goal=True)["fields"]}
        self.valves_at = int(fields["valves"]["offset"])
        self.goal_at = int(fields["goal"]["offset"])
        self.n_channels = truss.n_channels
        self.cos_cone = math.cos(math.radians(cone_deg))
        self.first = np.array([encode_valves(r[:1])[0] for r in gaits.rows], dtype=np.int64)
        # next action by gait and current valve state: the gait's next row, venting after its
        # last row; `holds` says which gaits hold a state. `fallback`: the first gait's next
        # row for a state some gait holds, venting from any other; -1: vented, choose a gait
        states = 1 << truss.n_channels
        self.next = np.zeros((len(gaits.rows), states), dtype=np.int64)
        self.holds = np.zeros((len(gaits.rows), states), dtype=bool)
        fallback = np.zeros(states, dtype=np.int64)
        taken = np.zeros(states, dtype=bool)
        for g, pattern in enumerate(gaits.rows):
            codes = encode_valves(pattern)
            self.next[g, codes[:-1]] = codes[1:]
            self.next[g, codes[-1]] = 0
            self.holds[g, codes] = True
            new = codes[~taken[codes]]
            fallback[new] = self.next[g, new]
            taken[codes] = True
        fallback[0] = -1
        self.fallback = fallback

    def choose(self, goal_body: np.ndarray) -> np.ndarray:
        """Gait index (B,) for goals (B, 2) in the body frame: forward inside the cone, else
        the turn towards the goal (left for a goal dead behind)."""
        g = np.asarray(goal_body, dtype=np.float64)
        dist = np.hypot(g[:, 0], g[:, 1])
        ahead = g[:, 0] >= self.cos_cone * dist
        return np.where(ahead, 0, np.where(g[:, 1] >= 0, 1, 2))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs)
        code = encode_valves(o[:, self.valves_at : self.valves_at + self.n_channels] > 0.5)
        gait = self.choose(o[:, self.goal_at : self.goal_at + 2])
        a = np.where(self.holds[gait, code], self.next[gait, code], self.fallback[code])
        pick = a < 0
        a[pick] = self.first[gait[pick]]
        return a
