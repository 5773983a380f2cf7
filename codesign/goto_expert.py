"""The goto expert: the GA's forward and turn_left sequences, and turn_left mirrored (a right
turn), chained towards the goal. The warm start of `truss-codesign train --task goto`
distils it into the policy (`codesign.goto_training`).

- Gaits. forward, turn_left, and turn_right = turn_left with every channel doing what its
  mirror channel did (`sim.mirror.mirror_valves`): on a mirror-symmetric truss with a
  mirror-symmetric channel map (every loaded map is one) that is the mirror image of the
  left turn, so it turns right at the same rate (tests/test_goto.py measures it).
- Cycle. A gait is played once through, one sequence row per control step, then every valve
  is vented for one step before the next gait starts (a gait whose sequence returns to an
  earlier valve state or vents is played only up to that row: see "What it reads"): every
  gait then starts from about the vented pose, as the GA evolved each sequence from the
  vented standing pose, and the vented state marks the end of a gait. The pause costs pace
  (`python -m bench.goto_expert` measures the forward walk with and without it).
- Choice. At each vented step the expert plans `LOOKAHEAD` gait cycles ahead and starts the
  plan that reaches the goal soonest. Each gait's cycle (its rows and the vented step) is
  measured once from the standing pose in the nominal world (`Gaits.moves`: the body
  centre's move and the turn it makes); a plan moves the goal by its cycles as the
  observation would see it, counts the goal reached part-way through a cycle whose move
  (taken as a straight line) passes within reach, and adds, after its last cycle, the turn
  to face the goal at the turns' rate and the walk to within reach at forward's pace. No
  constant is tuned to one design: it serves a turn that swings the body centre towards the
  turn or away from it, and any turn per cycle (`python -m bench.goto_expert` compares it
  with fixed cones around straight ahead; docs/experiments.md).
- What it reads. The expert's action is a function of the observation alone: the goal field
  and the valve state, which says where in its cycle the truss is, because the rows of each
  gait as played are different valve states and none is the vented one: `goto_gaits` plays
  a gait only up to the first row that repeats an earlier one or vents (`distinct_rows`;
  `Gaits.cuts` says which gaits it cut), and measures the cycle as played. A state that
  two gaits share is continued in the gait the goal's bearing picks when that gait holds
  it, else in the first gait (forward, turn_left, turn_right) that does. So the student
  policy can do exactly what the expert does; the expert knows the cycle phase only as the
  valves tell it. Any other valve state (a stray) is answered by venting, from where a gait
  starts again.
- It plays one row per control step, so it needs the control period to be the sequences'
  step (`expert_period`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from codesign.design_folder import Design
from sim.engine import Simulator, settled_start
from sim.errors import SettingError
from sim.goals import REACHED_M
from sim.mirror import mirror_valves
from sim.observation import build_observation, encode_valves, observation_layout, travel
from sim.truss import Truss

LOOKAHEAD = 5  # gait cycles the expert plans ahead
GAITS = ("forward", "turn_left", "turn_right")  # turn_right: turn_left mirrored


@dataclass(frozen=True)
class Gaits:
    """The expert's gaits: `rows[g]` (R_g, C) bool valve rows of gait `GAITS[g]`, each held
    for one control step of `step_seconds`; `moves[g]` = (forward m, left m, turn deg) of one
    cycle of gait g (its rows, then the vented step) from the standing pose, in its start
    frame, nominal world, float64 as training plays it."""

    rows: tuple[np.ndarray, ...]
    step_seconds: float
    moves: np.ndarray
    cuts: tuple[str, ...] = ()
    """One line per gait that goto plays only a part of (`distinct_rows`), saying which."""

    def cycle_seconds(self) -> np.ndarray:
        """Seconds (3,) of one cycle of each gait, the vented step included."""
        return np.array([(len(r) + 1) * self.step_seconds for r in self.rows])


def cycle_moves(design: Design, rows: tuple[np.ndarray, ...], step: float) -> np.ndarray:
    """(forward m, left m, turn deg) (3, 3) of one cycle of each gait from the standing pose."""
    truss = design.truss
    layout = {f["name"]: f for f in observation_layout(truss)["fields"]}
    h = int(layout["heading"]["offset"])
    out = np.zeros((len(rows), 3))
    start = settled_start(truss)[None]
    vented = np.zeros((1, truss.n_channels), dtype=bool)
    for g, pattern in enumerate(rows):
        sim = Simulator(
            truss,
            design.channel_map.channels[None],
            contraction=design.channel_map.contraction,
            dtype=np.float64,
        )
        sim.reset(start)
        for row in [*pattern, vented[0]]:
            sim.set_valves(row[None])
            sim.run(step)
        obs = build_observation(
            truss, sim.positions, sim.velocities, vented, np.zeros(1), start_positions=start
        )
        out[g, :2] = travel(truss, sim.positions, start)[0]
        out[g, 2] = math.degrees(math.atan2(obs[0, h + 1], obs[0, h]))
    return out


def goto_gaits(design: Design) -> Gaits:
    """forward, turn_left and the mirrored turn_left of a design, each cut before its first
    row the valves cannot tell apart from an earlier one (`distinct_rows`, module
    docstring); refuses, naming the cause, a truss without a mirror plane, sequences of
    different steps, a gait that starts vented, and gaits that as played do not advance or
    turn left."""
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
    cuts: list[str] = []
    rows = (
        np.asarray(fwd.pattern, dtype=bool),
        np.asarray(left.pattern, dtype=bool),
        mirror_valves(truss, np.asarray(left.pattern, dtype=bool)),
    )
    played = []
    for g, pattern in zip(GAITS, rows, strict=True):
        n, why = distinct_rows(pattern)
        if n == 0:
            raise SettingError(
                f"{where}: {g} row 0 is the vented state, which marks the end of a gait in "
                "goto; goto needs each of forward, turn_left and mirrored turn_left to start "
                "by pressurising a channel"
            )
        played.append(pattern[:n])
        if why:
            cuts.append(f"goto plays rows 0-{n - 1} of {g}'s {len(pattern)} ({why})")
    rows = tuple(played)
    moves = cycle_moves(design, rows, fwd.step_seconds)
    cut = "".join(f"; {c}" for c in cuts)
    if moves[0, 0] <= 0.0:
        raise SettingError(
            f"{where}: a cycle of the forward sequence as goto plays it moves the truss "
            f"{moves[0, 0]:+.3f} m forward; goto needs a forward gait that advances{cut}"
        )
    if min(moves[1, 2], -moves[2, 2]) <= 0.0:
        raise SettingError(
            f"{where}: a cycle of turn_left turns {moves[1, 2]:+.1f} deg (mirrored "
            f"{moves[2, 2]:+.1f}); goto needs a left turn that turns left{cut}"
        )
    return Gaits(rows, fwd.step_seconds, moves, tuple(cuts))


def distinct_rows(pattern: np.ndarray) -> tuple[int, str]:
    """How many rows (R, C) of a gait goto plays: those before the first that is the vented
    state or repeats an earlier row (the valves then could not tell where in the gait the
    truss is), and why it stops early ("" when it plays them all)."""
    seen: dict[int, int] = {}
    for r, code in enumerate(encode_valves(pattern).tolist()):
        if code == 0:
            return r, f"row {r} is the vented state"
        if code in seen:
            return r, f"row {r} is the same valve state as row {seen[code]}"
        seen[code] = r
    return len(pattern), ""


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

    def __init__(self, truss: Truss, gaits: Gaits) -> None:
        fields = {f["name"]: f for f in observation_layout(truss, goal=True)["fields"]}
        self.valves_at = int(fields["valves"]["offset"])
        self.goal_at = int(fields["goal"]["offset"])
        self.n_channels = truss.n_channels
        seconds = gaits.cycle_seconds()
        self.moves, self.seconds = gaits.moves, seconds
        self.pace = gaits.moves[0, 0] / seconds[0]  # m/s forward
        self.turn_rate = 0.5 * (gaits.moves[1, 2] - gaits.moves[2, 2]) / seconds[1:].mean()  # deg/s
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

    def time_left(self, goal_body: np.ndarray) -> np.ndarray:
        """Estimated seconds (B,) to reach goals (B, 2) in the body frame: the turn to face
        the goal at the turns' rate, then the walk to within reach at forward's pace."""
        g = np.asarray(goal_body, dtype=np.float64)
        bearing = np.degrees(np.abs(np.arctan2(g[:, 1], g[:, 0])))
        walk = np.maximum(np.hypot(g[:, 0], g[:, 1]) - REACHED_M, 0.0)
        return bearing / self.turn_rate + walk / self.pace

    def after(self, goal_body: np.ndarray, g: int) -> tuple[np.ndarray, np.ndarray]:
        """Goals (B, 2) seen from the body after a cycle of gait g, and the fraction (B,) of
        the cycle at which the centre passes within reach of the goal (inf: it does not; the
        move taken as a straight line)."""
        dx, dy, turn = self.moves[g]
        c, s = math.cos(math.radians(turn)), math.sin(math.radians(turn))
        x, y = goal_body[:, 0] - dx, goal_body[:, 1] - dy
        moved = np.stack([c * x + s * y, -s * x + c * y], axis=1)  # R(-turn) (goal - move)
        along = (goal_body[:, 0] * dx + goal_body[:, 1] * dy) / max(dx * dx + dy * dy, 1e-12)
        along = np.clip(along, 0.0, 1.0)
        miss = np.hypot(goal_body[:, 0] - along * dx, goal_body[:, 1] - along * dy)
        return moved, np.where(miss <= REACHED_M, along, np.inf)

    def plan_seconds(self, goal_body: np.ndarray, first: int) -> np.ndarray:
        """Seconds (B,) to reach goals (B, 2) starting with gait `first`, then the best
        `LOOKAHEAD - 1` gaits, then `time_left`."""
        goal = np.asarray(goal_body, dtype=np.float64)
        best = np.full(len(goal), np.inf)
        for rest in itertools.product(range(len(self.moves)), repeat=LOOKAHEAD - 1):
            g, spent, done = goal, np.zeros(len(goal)), np.full(len(goal), np.inf)
            for k in (first, *rest):
                g, part = self.after(g, k)
                done = np.where(
                    np.isinf(done) & np.isfinite(part), spent + part * self.seconds[k], done
                )
                spent = spent + self.seconds[k]
            best = np.minimum(best, np.where(np.isfinite(done), done, spent + self.time_left(g)))
        return best

    def choose(self, goal_body: np.ndarray) -> np.ndarray:
        """Gait index (B,) for goals (B, 2) in the body frame: the first gait of the plan of
        `LOOKAHEAD` cycles, each as measured from the standing pose, that reaches the goal
        soonest (ties: the first gait)."""
        cost = [self.plan_seconds(goal_body, g) for g in range(len(self.moves))]
        return np.argmin(np.stack(cost, axis=1), axis=1)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs)
        code = encode_valves(o[:, self.valves_at : self.valves_at + self.n_channels] > 0.5)
        gait = self.choose(o[:, self.goal_at : self.goal_at + 2])
        a = np.where(self.holds[gait, code], self.next[gait, code], self.fallback[code])
        pick = a < 0
        a[pick] = self.first[gait[pick]]
        return a
