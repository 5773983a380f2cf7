"""Motion tasks: named objective functions of a simulated trajectory, in physical units.

A `Task` turns a `Trajectory` (positions (T, B, V, 3) of B designs) into physical measures
(metres, degrees) and one maximised objective per design. Every task shares one set of body
measures (`body_measures`) so reports and the RL reward read the same numbers:

- heading and forward/lateral travel of the body group, as `sim.motion` defines them (the
  host prints the same numbers): the heading at the end and its largest magnitude over the
  frames (`max_abs_heading_deg`), the body centroid's displacement along/across the front.
  Travel (`forward_m`, `lateral_m`, `walked`) counts whole gait cycles of a looped pattern
  (`Trajectory.cycle_s`): it is read where the last whole cycle ends, so a rollout that ends
  mid-lunge earns nothing for the lunge, and forward is at most the last cycle's advance
  times the cycles played, so a gait that lunges in its first cycle and then stands earns
  the pace it keeps, not the lunge. Without a cycle it is the last frame's (as
  `sim.motion.motion`);
- tilt: angle of the tabletop's best-fit 3-D rotation from the start pose applied to the
  vertical (the standing table's tabletop is level, so this is its tilt to the horizontal),
  at the end and its largest value over the frames (`max_tilt_deg`);
- height: mean height of the tabletop joints, and its drop as metres and as a fraction;
- held: over the frames of the last `hold_s` seconds, the tilt's range (`held_tilt_min_deg`,
  `held_tilt_max_deg`) and the least drop (`held_drop_m`). Posture tasks score these, so a
  posture counts only when it is held, not when a swing passes through it at the last frame;
- cheating: `clearance_m` is the lowest any non-leg joint came during the rollout
  (`Trajectory.z_min`); below `CONTACT_M` the body touched the ground. `fallen` is that, or the
  body tipped over by more than `FALLEN_TILT_DEG`. A fallen design scores `-fall_penalty`,
  worse than any honest score, so no objective can be won by falling or collapsing.

The walking tasks (forward, turn_left) walk like a table: the tabletop stays within
`WALK_LEVEL_LIMIT_DEG` of level at every frame (`max_tilt_deg`). Tilt costs per degree from
`WALK_LEVEL_MARGIN_DEG` below the limit (a gradient and a margin for a search), four times as
much beyond it (`_level_kept`), as `lower` pays for its tilt; the goal (`Task.met`) checks the
limit itself.

Register a new task with `register_task(Task(...))`; the GA looks tasks up by name only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sim.engine import Trajectory, settled_start
from sim.errors import SettingError
from sim.motion import body_nodes, headings_deg, travel_m
from sim.truss import Truss

CONTACT_M = 1e-3  # a non-leg joint lower than this touched the ground
FALLEN_TILT_DEG = 75.0  # a body tipped further than this has fallen over
TOP_GROUPS = ("tabletop", "top", "body")  # first of these with >= 3 joints is "the top"

Measures = dict[str, np.ndarray]


def _group_or_all(truss: Truss, names: tuple[str, ...], min_nodes: int) -> np.ndarray:
    """Node indices of the first named group with at least `min_nodes` joints, else all."""
    for g in names:
        if g in truss.groups and len(truss.groups[g]) >= min_nodes:
            return truss.group(g)
    return np.arange(truss.n_nodes)


def top_nodes(truss: Truss) -> np.ndarray:
    """Joints of the tabletop (or `top`, or `body`) for height and tilt."""
    return _group_or_all(truss, TOP_GROUPS, 3)


def non_leg_nodes(truss: Truss) -> np.ndarray:
    """Joints that must never touch the ground (empty when the truss names no legs)."""
    legs = truss.leg_nodes
    if len(legs) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.setdiff1d(np.arange(truss.n_nodes), legs)


def best_fit_rotation(ref: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) best taking centred ref (..., N, 3) onto pts (Kabsch)."""
    a = ref - ref.mean(axis=-2, keepdims=True)
    b = pts - pts.mean(axis=-2, keepdims=True)
    h = np.swapaxes(a, -1, -2) @ b
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones(h.shape[:-1])
    fix[..., -1] = d
    return np.swapaxes(vt, -1, -2) @ (fix[..., :, None] * np.swapaxes(u, -1, -2))


def tilt_of(ref: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Angle (degrees) by which the best-fit rotation from ref to pts tips the vertical."""
    r = best_fit_rotation(ref, pts)
    return np.degrees(np.arctan2(np.hypot(r[..., 0, 2], r[..., 1, 2]), r[..., 2, 2]))


def top_tilt_deg(truss: Truss, start: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """The tabletop's tilt (T, B) in degrees at frames (T, B, V, 3) from the start pose
    (B, V, 3): the best-fit rotation of its joints, in float64. Each frame's tilt depends
    on that frame alone, so a recorder may compute them one frame at a time
    (`Trajectory.top_tilt_deg`)."""
    top = top_nodes(truss)
    tops = np.asarray(frames, dtype=np.float64)[:, :, top]
    ref = np.asarray(start, dtype=np.float64)[:, top]
    return tilt_of(np.broadcast_to(ref[None], tops.shape), tops)


def nonleg_clearance(truss: Truss, z_min: np.ndarray) -> np.ndarray:
    """The lowest height (B,) any non-leg joint reached, from the lowest height of every joint
    (B, V) (`Trajectory.z_min`, `Simulator.z_min.T`); inf when the truss names no legs."""
    nonleg = non_leg_nodes(truss)
    z = np.asarray(z_min, dtype=np.float64)
    return z[:, nonleg].min(axis=1) if len(nonleg) else np.full(z.shape[0], np.inf)


def body_tilt_deg(truss: Truss, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """How far (B,) degrees the body group tipped from poses start to end (B, V, 3) (0 when
    it has fewer than 3 joints)."""
    body = body_nodes(truss)
    if len(body) < 3:
        return np.zeros(len(start))
    return tilt_of(np.asarray(start)[:, body], np.asarray(end)[:, body])


def fallen_rule(contact: np.ndarray, body_tilt: np.ndarray, end: np.ndarray) -> np.ndarray:
    """The fall rule of every task: a non-leg joint touched the ground (`contact`), or the body
    tipped by more than `FALLEN_TILT_DEG`, or the pose `end` (B, V, 3) is not finite."""
    end = np.asarray(end)
    return contact | (body_tilt > FALLEN_TILT_DEG) | ~np.isfinite(end).all(axis=(1, 2))


def fallen_now(truss: Truss, start: np.ndarray, pos: np.ndarray, z_min: np.ndarray) -> np.ndarray:
    """Whether (B,) trusses that started at poses `start` and are at `pos` (B, V, 3), their
    joints having come as low as `z_min` (B, V), have fallen by `fallen_rule`: what a
    rollout's measures say of one ending now."""
    contact = nonleg_clearance(truss, z_min) < CONTACT_M
    return fallen_rule(contact, body_tilt_deg(truss, start, pos), pos)


def walked(
    truss: Truss,
    start: np.ndarray,
    pos: np.ndarray,
    times: np.ndarray,
    cycle_s: float | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Forward and lateral travel (B,) of a rollout whose frames (T, B, V, 3) at `times`
    end with the last; the whole cycles of a looped pattern of period `cycle_s` count.

    Read at the frame where the last whole cycle ends (the last frame when there is no cycle
    or the rollout is shorter than one). With n >= 2 cycles played, forward is at most n
    times the last cycle's advance (the frame one cycle earlier to the cycle's end): a walk
    that keeps its pace is paid the distance it walked, one that stops is paid the pace it
    kept."""
    k, n = len(times) - 1, 0
    if cycle_s is not None:
        n = int(np.floor((times[k] - times[0]) / cycle_s + 1e-9))
        if n >= 1:
            k = int(np.searchsorted(times, times[0] + n * cycle_s + 1e-9)) - 1
    forward, lateral = travel_m(truss, start, pos[k])
    if n >= 2:
        j = int(np.searchsorted(times, times[k] - cycle_s - 1e-9))
        forward = np.minimum(forward, n * (forward - travel_m(truss, start, pos[j])[0]))
    return forward, lateral


def body_measures(truss: Truss, traj: Trajectory, hold_s: float = 0.0) -> Measures:
    """Physical measures (B,) of every design's rollout, shared by all tasks; the `held_*`
    ones over the frames of the last `hold_s` seconds (the last frame alone when 0), travel
    over whole cycles of `traj.cycle_s` (`walked`)."""
    return body_measures_at(truss, traj, [len(traj.times) - 1], hold_s)[0]


def body_measures_at(
    truss: Truss, traj: Trajectory, ends: list[int], hold_s: float = 0.0
) -> list[Measures]:
    """`body_measures` of the rollout had it ended at each frame index of `ends`, computed
    from one pass over the frames (`Trajectory.until` is the rollout ended there; its
    `z_min` is the whole rollout's, so every end counts a touch of the ground)."""
    pos = np.asarray(traj.positions, dtype=np.float64)  # (T, B, V, 3)
    start = pos[0]
    top = top_nodes(truss)
    times = np.asarray(traj.times, dtype=np.float64)
    last = max(ends)
    headings = headings_deg(truss, pos[: last + 1])  # (T, B)
    max_abs_heading = np.maximum.accumulate(np.abs(headings), axis=0)
    tops = pos[: last + 1, :, top]
    if traj.top_tilt_deg is None:
        tilts = top_tilt_deg(truss, start, pos[: last + 1])
    else:
        tilts = np.asarray(traj.top_tilt_deg[: last + 1], dtype=np.float64)
    max_tilts = np.maximum.accumulate(tilts, axis=0)
    h0 = start[:, top, 2].mean(axis=1)
    drops = h0[None] - tops[..., 2].mean(axis=2)  # (T, B)
    clearance = nonleg_clearance(truss, traj.z_min)
    contact = clearance < CONTACT_M
    out = []
    for k in ends:
        t_end = times[k]
        forward, lateral = walked(truss, start, pos, times[: k + 1], traj.cycle_s)
        end = pos[k]
        held = times[: k + 1] >= t_end - hold_s - 1e-9
        body_tilt = body_tilt_deg(truss, start, end)
        fallen = fallen_rule(contact, body_tilt, end)
        h1 = end[:, top, 2].mean(axis=1)
        out.append(
            {
                "forward_m": forward,
                "lateral_m": lateral,
                "heading_deg": headings[k],
                "max_abs_heading_deg": max_abs_heading[k],
                "tilt_deg": tilts[k],
                "max_tilt_deg": max_tilts[k],
                "held_tilt_min_deg": tilts[: k + 1][held].min(axis=0),
                "held_tilt_max_deg": tilts[: k + 1][held].max(axis=0),
                "held_drop_m": drops[: k + 1][held].min(axis=0),
                "height_m": h1,
                "start_height_m": h0,
                "drop_m": h0 - h1,
                "drop_frac": (h0 - h1) / np.maximum(h0, 1e-9),
                "body_tilt_deg": body_tilt,
                "clearance_m": clearance,
                "nonleg_contact": contact,
                "fallen": fallen,
                "duration_s": np.full(h0.shape, float(t_end - times[0])),
            }
        )
    return out


@dataclass(frozen=True)
class Task:
    """A named motion task: rollout length, measures and a maximised objective.

    `score(measures) -> (B,)` is the honest objective in `units`; `objective` replaces it by
    `-fall_penalty` for designs that fell or touched the ground with a non-leg joint.
    `extra(measures) -> dict` adds task-specific measures (errors to targets). `resolution` is
    the smallest objective difference a user would care about (pick rules rank on objectives
    rounded to it); `enough` the objective at which the task is done well enough that more
    earns nothing (pick rules rank min(objective, enough)), e.g. a turn within 5 degrees of
    its target. `floor(truss)` is the objective a design must reach to do the task at all
    (walk 0.5 m/min, turn or tilt within the tolerance, lower 20 % of the standing height):
    pick rules prefer designs that reach every task's floor. `pose` marks a
    task that asks for a posture rather than a gait (lower, tilt): refinement then also tries
    holding every constant valve state. `goal` states the task's target in words and
    `target(measures) -> (B,) bool` checks it on physical measures (`met` adds: not fallen),
    for reports that say met or missed. A task that `stops` (turn_left) is one whose open-loop
    sequence may end at any row end within `seconds`, because a turn that has turned far
    enough is done: the search scores a design's best such end
    (`codesign.rollouts.stop_objectives`) and saves its sequence to play that long.
    A task that `takes_goal` (goto) has a goal per episode that a trajectory alone does not
    hold: its episodes (`codesign.goto`) measure themselves and score those measures with
    `score` and `met`; `measure` refuses it, and the search does not evolve it.
    """

    name: str
    seconds: float
    description: str
    score: Callable[[Measures], np.ndarray]
    units: str
    fall_penalty: float
    extra: Callable[[Measures], Measures] | None = field(default=None)
    pose: bool = False
    resolution: float = 0.0  # smallest objective difference that matters, for picking
    enough: float = np.inf  # objective beyond which a user gains nothing, for picking
    floor: Callable[[Truss], float] | None = None  # objective that does the task at all
    hold_s: float = 0.0  # the held_* measures span the last hold_s seconds
    stops: bool = False  # the sequence may end at any row end within `seconds` (see below)
    goal: str = ""  # the target in words
    target: Callable[[Measures], np.ndarray] | None = None  # which designs reach the goal
    takes_goal: bool = False  # goal-conditioned: measured per episode against its goal
    limit_s: float = 0.0  # the goal's time limit when longer than `seconds` (`time_limit_s`)

    @property
    def time_limit_s(self) -> float:
        """The goal's time limit: `limit_s`, or the rollout's `seconds` when longer. A task
        that stops may allow more than its search rollout: the search scores the sequence's
        best stop within `seconds`, a policy plays episodes of the whole limit, so that in a
        world slower than the nominal one it can keep going to the target."""
        return max(self.limit_s, self.seconds)

    def played_seconds(self, sequence_seconds: float) -> float:
        """How long a sequence of this task plays in `evaluate`'s open loop and a policy's
        episode: a task that stops plays its whole time limit, holding the last row after the
        stop; any other its sequence's seconds."""
        return self.time_limit_s if self.stops else sequence_seconds

    def met(self, m: Measures) -> np.ndarray:
        """Which designs (B,) of measures `m` reach the goal without falling (all that did
        not fall when the task states no target)."""
        ok = ~np.asarray(m["fallen"], dtype=bool)
        return ok if self.target is None else ok & np.asarray(self.target(m), dtype=bool)

    def floor_for(self, truss: Truss) -> float:
        """This task's floor on `truss` (-inf when the task names none)."""
        return -np.inf if self.floor is None else float(self.floor(truss))

    def measure(self, truss: Truss, traj: Trajectory) -> Measures:
        """Physical measures (B,) per design, including this task's own errors and score."""
        return self.measure_at(truss, traj, [len(traj.times) - 1])[0]

    def measure_at(self, truss: Truss, traj: Trajectory, ends: list[int]) -> list[Measures]:
        """`measure` of the rollout had it ended at each frame index of `ends`."""
        if self.takes_goal:
            raise SettingError(
                f"task {self.name!r} is measured against each episode's goal (codesign.goto), "
                "not from a trajectory alone"
            )
        out = body_measures_at(truss, traj, ends, self.hold_s)
        for m in out:
            if self.extra is not None:
                m.update(self.extra(m))
            m["score"] = np.asarray(self.score(m), dtype=np.float64)
        return out

    def objective(self, truss: Truss, traj: Trajectory) -> np.ndarray:
        """Maximised objective (B,) in `units`, `-fall_penalty` for fallen designs."""
        m = self.measure(truss, traj)
        return np.where(m["fallen"], -self.fall_penalty, m["score"])


TASKS: dict[str, Task] = {}


def register_task(task: Task, replace: bool = False) -> Task:
    """Add a task to the registry (refusing to silently replace one with the same name)."""
    if task.name in TASKS and not replace:
        raise ValueError(f"task {task.name!r} is already registered")
    TASKS[task.name] = task
    return task


def get_task(name: str) -> Task:
    """Look a task up by name, with an error listing the known ones."""
    if name not in TASKS:
        raise SettingError(f"unknown task {name!r} (known: {', '.join(sorted(TASKS))})")
    return TASKS[name]


def fell(task: str, objective: np.ndarray | float) -> np.ndarray:
    """Whether objective values of `task` are its fall penalty: a design that fell (or put a
    non-leg joint down) scores exactly `-fall_penalty`, which is no measure of the task. A
    task the registry does not know (a test's own objective) never falls."""
    t = TASKS.get(task)
    obj = np.asarray(objective, dtype=np.float64)
    return np.zeros(obj.shape, dtype=bool) if t is None else obj == -t.fall_penalty


def show_objective(task: str, value: float, spec: str = ".3g") -> str:
    """An objective as text: `fell` for the fall penalty, else the number."""
    return "fell" if bool(fell(task, value)) else format(float(value), spec)


HEADING_SLACK_DEG = 5.0  # heading drift allowed for free while walking forward
HEADING_COST_M_PER_DEG = 0.05  # forward score lost per degree of drift beyond the slack
LEVEL_SLACK_DEG = 4.0  # tabletop tilt allowed for free while lowering (target: within 5)
LEVEL_COST_M_PER_DEG = 0.05  # drop score lost per degree of tilt beyond the slack
FORWARD_SECONDS = 24.0  # the forward task's rollout
TURN_SECONDS = (
    36.0  # the turn's search rollout; its sequence may stop at an earlier row end (`Task.stops`)
)
TURN_LIMIT_SECONDS = 60.0  # the turn's time limit: a policy's episode
FORWARD_FLOOR_M_PER_MIN = 0.5  # a walk slower than this does not count as walking
LOWER_FLOOR_FRAC = 0.2  # lowering less than this fraction of the standing height does not count
HOLD_SECONDS = 2.0  # a posture (lower, tilt) counts only when held over the rollout's last 2 s
WALK_LEVEL_LIMIT_DEG = 15.0  # forward and turn_left keep the tabletop this close to level
WALK_HEADING_LIMIT_DEG = 10.0  # forward's goal: the heading never drifts further
LOWER_LEVEL_LIMIT_DEG = 5.0  # lower's goal: the tabletop stays this close to level
WALK_LEVEL_MARGIN_DEG = 2.0  # their tilt cost starts this far below the limit
WALK_LEVEL_STEEPER = 3.0  # beyond the limit the cost per degree is 1 + this times as large
FORWARD_LEVEL_COST_M_PER_DEG = 0.05  # forward score lost per degree of tilt beyond the slack
TURN_LEVEL_COST_DEG_PER_DEG = 1.0  # turn score lost per degree of tilt beyond the slack


def standing_height(truss: Truss) -> float:
    """Mean height of the top joints in the settled standing pose (m)."""
    return float(settled_start(truss)[top_nodes(truss), 2].mean())


def _level_kept(
    score: np.ndarray, max_tilt: np.ndarray, limit: float, cost: float, fall_penalty: float
) -> np.ndarray:
    """A walk's `score` (B,) with its tabletop kept level, scored the way `lower` scores its
    level: less `cost` per degree of the largest tilt beyond `limit - WALK_LEVEL_MARGIN_DEG`,
    and `WALK_LEVEL_STEEPER` times that more per degree beyond `limit`, so a search climbs
    towards the limit from either side (a cliff at the limit measured worse; see
    docs/experiments.md). Never below -fall_penalty / 2 (unless `score` already was), so a
    tilted walk always ranks above a fall."""
    over_slack = np.maximum(max_tilt - (limit - WALK_LEVEL_MARGIN_DEG), 0.0)
    over_limit = np.maximum(max_tilt - limit, 0.0)
    s = score - cost * (over_slack + WALK_LEVEL_STEEPER * over_limit)
    return np.maximum(s, np.minimum(score, -fall_penalty / 2))


def _forward_score(m: Measures) -> np.ndarray:
    drift = np.maximum(m["max_abs_heading_deg"] - HEADING_SLACK_DEG, 0.0)
    return m["forward_m"] - HEADING_COST_M_PER_DEG * drift


def _lower_score(m: Measures) -> np.ndarray:
    off_level = np.maximum(m["max_tilt_deg"] - LEVEL_SLACK_DEG, 0.0)
    return m["held_drop_m"] - LEVEL_COST_M_PER_DEG * off_level


def forward_task(
    level_limit_deg: float = WALK_LEVEL_LIMIT_DEG,
    name: str = "forward",
    seconds: float = FORWARD_SECONDS,
) -> Task:
    """Walk along the truss's front keeping its heading and the tabletop within
    `level_limit_deg` of level; objective in metres (see `_forward_score`, `_level_kept`).
    The floor is `FORWARD_FLOOR_M_PER_MIN` over the rollout."""
    floor_m = FORWARD_FLOOR_M_PER_MIN * seconds / 60.0
    resolution, fall_penalty, cost = 0.01, 5.0, FORWARD_LEVEL_COST_M_PER_DEG

    def score(m: Measures) -> np.ndarray:
        s = _forward_score(m)
        return _level_kept(s, m["max_tilt_deg"], level_limit_deg, cost, fall_penalty)

    return Task(
        name=name,
        seconds=seconds,
        description="walk along the truss's front keeping its heading and the tabletop within "
        f"{level_limit_deg:g} degrees of level; score = metres forward over whole cycles of a "
        "looped sequence (at most the last cycle's advance times the cycles played) minus "
        f"{HEADING_COST_M_PER_DEG} m per degree of the largest heading drift beyond "
        f"{HEADING_SLACK_DEG:g} and {cost} m per degree of the largest tabletop tilt beyond "
        f"{level_limit_deg - WALK_LEVEL_MARGIN_DEG:g}, {cost * (1 + WALK_LEVEL_STEEPER):g} m "
        f"per degree beyond {level_limit_deg:g}",
        score=score,
        units="m",
        resolution=resolution,
        floor=lambda truss: floor_m,
        fall_penalty=fall_penalty,
        extra=lambda m: {"forward_m_per_min": m["forward_m"] * 60.0 / m["duration_s"]},
        goal=f">= {FORWARD_FLOOR_M_PER_MIN:g} m/min, heading within {WALK_HEADING_LIMIT_DEG:g} "
        f"deg, tabletop within {level_limit_deg:g} deg of level",
        target=lambda m: (
            (m["forward_m_per_min"] >= FORWARD_FLOOR_M_PER_MIN)
            & (m["max_abs_heading_deg"] <= WALK_HEADING_LIMIT_DEG)
            & (m["max_tilt_deg"] <= level_limit_deg)
        ),
    )


def turn_task(
    target_deg: float = 90.0,
    name: str = "turn_left",
    seconds: float = TURN_SECONDS,
    tolerance_deg: float = 10.0,
    level_limit_deg: float = WALK_LEVEL_LIMIT_DEG,
    limit_s: float = TURN_LIMIT_SECONDS,
) -> Task:
    """Turn in place to `target_deg` (positive = left) within `limit_s`, keeping the tabletop
    within `level_limit_deg` of level; objective = -|heading error| in deg, less the tilt
    cost of `_level_kept`. The search's rollout lasts `seconds` and the sequence stops at the
    row end the search finds best within it (`Task.stops`), so a slow level turn stops when
    it has turned far enough instead of having to turn at the one rate that lands on the
    target at `seconds`; a policy's episode lasts the whole `limit_s`. Picking counts
    errors below half the tolerance as equally good (a margin for the world not being the
    nominal one)."""
    resolution, fall_penalty, cost = 1.0, 720.0, TURN_LEVEL_COST_DEG_PER_DEG

    def score(m: Measures) -> np.ndarray:
        return _level_kept(
            -m["turn_error_deg"], m["max_tilt_deg"], level_limit_deg, cost, fall_penalty
        )

    return Task(
        enough=-tolerance_deg / 2,
        floor=lambda truss: -tolerance_deg,
        name=name,
        seconds=seconds,
        limit_s=limit_s,
        stops=True,
        description=f"turn {target_deg:g} degrees {'left' if target_deg >= 0 else 'right'} "
        f"keeping the tabletop within {level_limit_deg:g} degrees of level; score = minus the "
        f"heading error minus {cost:g} degree per degree of the largest tabletop tilt beyond "
        f"{level_limit_deg - WALK_LEVEL_MARGIN_DEG:g}, {cost * (1 + WALK_LEVEL_STEEPER):g} per "
        f"degree beyond {level_limit_deg:g}",
        score=score,
        units="deg",
        resolution=resolution,
        fall_penalty=fall_penalty,
        extra=lambda m: {"turn_error_deg": np.abs(m["heading_deg"] - target_deg)},
        goal=f"{target_deg:g} +- {tolerance_deg:g} deg within {limit_s:g} s, tabletop within "
        f"{level_limit_deg:g} deg of level",
        target=lambda m: (
            (m["turn_error_deg"] <= tolerance_deg) & (m["max_tilt_deg"] <= level_limit_deg)
        ),
    )


def tilt_task(
    target_deg: float = 45.0,
    name: str = "tilt",
    seconds: float = 12.0,
    tolerance_deg: float = 5.0,
    hold_s: float = HOLD_SECONDS,
) -> Task:
    """Tilt the tabletop to `target_deg` and hold it; objective = -(largest |tilt error| over
    the last `hold_s` seconds) in degrees. Picking counts errors below half the tolerance as
    equally good."""
    return Task(
        enough=-tolerance_deg / 2,
        floor=lambda truss: -tolerance_deg,
        name=name,
        seconds=seconds,
        description=f"tilt the tabletop to {target_deg:g} degrees and hold it for the last "
        f"{hold_s:g} s",
        score=lambda m: -m["tilt_error_deg"],
        units="deg",
        resolution=1.0,
        fall_penalty=180.0,
        extra=lambda m: {
            "tilt_error_deg": np.maximum(
                np.abs(m["held_tilt_min_deg"] - target_deg),
                np.abs(m["held_tilt_max_deg"] - target_deg),
            )
        },
        pose=True,
        hold_s=hold_s,
        goal=f"{target_deg:g} +- {tolerance_deg:g} deg, held {hold_s:g} s",
        target=lambda m: m["tilt_error_deg"] <= tolerance_deg,
    )


register_task(forward_task())
register_task(turn_task())
register_task(
    Task(
        name="lower",
        seconds=12.0,
        description="lower the tabletop keeping it level; score = least metres of drop over "
        f"the last {HOLD_SECONDS:g} s minus "
        f"{LEVEL_COST_M_PER_DEG} m per degree of the largest tilt beyond {LEVEL_SLACK_DEG:g}",
        score=_lower_score,
        units="m",
        resolution=0.01,
        floor=lambda truss: LOWER_FLOOR_FRAC * standing_height(truss),
        fall_penalty=1.0,
        pose=True,
        hold_s=HOLD_SECONDS,
        goal=f">= {LOWER_FLOOR_FRAC:.0%} of the standing height, held {HOLD_SECONDS:g} s, "
        f"within {LOWER_LEVEL_LIMIT_DEG:g} deg of level",
        target=lambda m: (
            (m["held_drop_m"] >= LOWER_FLOOR_FRAC * m["start_height_m"])
            & (m["max_tilt_deg"] <= LOWER_LEVEL_LIMIT_DEG)
        ),
    )
)
register_task(tilt_task())


GOAL_RADIUS_M = 2.0  # goto's goals lie within this of the start's body centre
REACH_BONUS_M = 1.0  # goto's score for reaching the goal, in metres of progress


def goto_task(radius_m: float = GOAL_RADIUS_M, name: str = "goto") -> Task:
    """Bring the body centre within `sim.goals.REACHED_M` of a goal on the floor, facing any
    way, inside the goal's time limit (`sim.goals.time_limit_s` of its distance), without
    falling; goals lie within `radius_m` of the start in any direction. A goal-conditioned
    task (`Task.takes_goal`): its episodes (`codesign.goto`) measure `start_distance_m`,
    `goal_distance_m` (at the end), `reached`, `reach_s` and `fallen`. Score = metres of
    distance gained plus `REACH_BONUS_M` when reached, which is what the episode's shaped
    rewards add up to. `seconds` is the time limit of the farthest goal, so a policy's
    episode (and its observed progress) covers every goal's limit; the fall penalty is the
    radius, so returns scale like the other tasks' (a fall is -1)."""
    from sim.goals import REACHED_M, time_limit_s

    return Task(
        name=name,
        seconds=time_limit_s(radius_m),
        description=f"walk the body centre to within {REACHED_M:g} m of a goal up to "
        f"{radius_m:g} m away in any direction, inside its time limit; score = metres gained "
        f"towards the goal plus {REACH_BONUS_M:g} when reached",
        score=lambda m: m["start_distance_m"] - m["goal_distance_m"] + REACH_BONUS_M * m["reached"],
        units="m",
        fall_penalty=radius_m,
        resolution=0.01,
        takes_goal=True,
        goal=f"within {REACHED_M:g} m of the goal inside {time_limit_s(0):g} s + "
        f"{time_limit_s(1) - time_limit_s(0):g} s per metre of its distance, no fall",
        target=lambda m: np.asarray(m["reached"], dtype=bool),
    )


register_task(goto_task())
