"""The goal-conditioned task `goto` (`codesign.tasks.goto_task`): its episodes, how a batch of
them is stepped, and how a list of them is played to the end.

Episode. A world drawn as every episode's (`codesign.worlds.draw_episode`: physics
multipliers, start yaw and offset) and then a goal, uniform in the disc of radius
`GOAL_RADIUS_M` around the start's body centre, in the start frame (`sim.goals`: x along the
start pose's front, y to its left). The policy observes `truss-obs/2` with the goal field
(`sim.observation`: the goal seen from its current body frame). After every control step
the episode checks, as the host's goal run does (`host.goals_run`): reached when the body
centre is within `sim.goals.REACHED_M` of the goal; fallen by the tasks' fall rule
(`codesign.tasks.fallen_now`); timed out when `sim.goals.time_limit_s` of the goal's
distance has passed. Reached counts before timed out at the same step, and a fall before
both. A goal within reach of the start is reached at 0 s (the host ends such a leg before its
first step); its episode still takes the one step an env must.

Progress is t / n_steps with n_steps the task's `seconds` (the farthest goal's time limit) in
control periods: what the host computes from the policy's `episode_seconds`, so it is the
clock since the start, the same for every goal, never the fraction of this goal's limit.

Reward: the increments of the goto score, metres gained towards the goal per step plus
`REACH_BONUS_M` at the step that reaches it (the return is the score,
`codesign.tasks.goto_task`); a fall makes the episode's return `-fall_penalty`. Rewards are
divided by the fall penalty (the goal radius), so returns lie in about [-1, 1.5] like the
other tasks'. `reward="terminal"` is not offered: the score is paid as it accrues.

Batches. `GotoBatch` steps B slots in one simulator; each slot's episode ends on its own and
the slot starts its next one in place (`sim.engine.Simulator.restart`), so episodes of
different lengths share a batch without idle slots. `GotoVecEnv` is the training env
(`codesign.vecenv.StatefulVecEnv`, same-step autoreset, each slot drawing its next episode
from its own generator); `play_goto` plays a fixed list of episodes (held-out worlds,
validation, the warm start's data) to the end. A batched design moves as it would alone
(`Simulator.restart`), so an episode's outcome does not depend on the slot it ran in.
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from codesign.design_folder import Design
from codesign.env import EnvConfig, start_pose
from codesign.tasks import GOAL_RADIUS_M, REACH_BONUS_M, Task, fallen_now
from codesign.vecenv import check_actions, derive_env_seeds
from codesign.worlds import (
    EVAL_SEED,
    EVALUATION_RANGES,
    GOAL_EVAL_WORLDS,
    EpisodeDraw,
    Randomization,
    draw_episode,
    place,
)
from sim.engine import Simulator, Variation
from sim.errors import SettingError
from sim.goals import goal_status, time_limit_s
from sim.observation import build_observation, decode_actions, observation_size, travel
from sim.truss import Truss

DISTANCE_BANDS_M = (0.0, 0.5, 1.0, 1.5, GOAL_RADIUS_M)
"""Bands of the goal's distance the goto evaluation reports success in."""


@dataclass(frozen=True)
class GoalEpisode:
    """One goto episode: its world and its goal (2,), metres in the start frame."""

    world: EpisodeDraw
    goal: tuple[float, float]

    @property
    def distance_m(self) -> float:
        return float(math.hypot(*self.goal))


def draw_goal(rng: np.random.Generator, radius_m: float = GOAL_RADIUS_M) -> tuple[float, float]:
    """A goal uniform in the disc of `radius_m` around the origin: two draws, radius then
    bearing (the square root makes the density uniform over the area)."""
    r = radius_m * math.sqrt(float(rng.random()))
    a = float(rng.uniform(-math.pi, math.pi))
    return (r * math.cos(a), r * math.sin(a))


def draw_goal_episode(
    rng: np.random.Generator, ranges: Randomization | None, radius_m: float = GOAL_RADIUS_M
) -> GoalEpisode:
    """An episode: its world from `ranges` (None: the nominal world), then its goal."""
    world = EpisodeDraw() if ranges is None else draw_episode(rng, ranges)
    return GoalEpisode(world, draw_goal(rng, radius_m))


def goal_episodes(
    n: int, seed: int, ranges: Randomization | None, radius_m: float = GOAL_RADIUS_M
) -> list[GoalEpisode]:
    """n episodes, episode i drawn from its own generator `SeedSequence(seed).spawn(n)[i]`
    (as `evaluate` draws its worlds, so goto's held-out worlds are the other tasks' too)."""
    return [
        draw_goal_episode(np.random.default_rng(s), ranges, radius_m)
        for s in np.random.SeedSequence(seed).spawn(n)
    ]


def held_out_goal_episodes(n: int = GOAL_EVAL_WORLDS, seed: int = EVAL_SEED) -> list[GoalEpisode]:
    """The goto evaluation's episodes: `evaluate`'s worlds (random yaw and offset, friction
    +-30 %, actuator speed +-20 %), each with a goal uniform within `GOAL_RADIUS_M`."""
    return goal_episodes(n, seed, EVALUATION_RANGES)


@dataclass
class Ended:
    """The episodes that ended at one step: slot indices and their outcomes (each (n,))."""

    slots: np.ndarray
    reached: np.ndarray
    fallen: np.ndarray
    time_s: np.ndarray  # when the goal was reached, else when the episode ended
    start_distance_m: np.ndarray
    goal_distance_m: np.ndarray
    steps: np.ndarray  # control steps the episode took


class GotoBatch:
    """B slots of goto episodes of one design in one simulator (see the module docstring)."""

    def __init__(
        self,
        truss: Truss,
        channels: np.ndarray,
        task: Task,
        config: EnvConfig,
        num: int,
        contraction: np.ndarray | None = None,
    ) -> None:
        if not task.takes_goal:
            raise SettingError(f"task {task.name!r} takes no goal; GotoBatch plays goal tasks")
        if config.reward != "shaped":
            raise SettingError(f"{task.name}: the reward is shaped (the score as it accrues)")
        config.ranges.validate()
        self.truss, self.task, self.config, self.num = truss, task, config, num
        self.channels = np.broadcast_to(np.asarray(channels, dtype=np.int64), (num, truss.n_beams))
        self.period = float(config.control_period_s or truss.step_seconds)
        self.n_steps = max(1, round(float(config.episode_seconds or task.seconds) / self.period))
        self.return_scale = float(task.fall_penalty)
        self.dtype = np.dtype(config.dtype).type
        nominal = Simulator(truss, self.channels[:1], contraction=contraction, dtype=self.dtype)
        self.time_step = nominal.dt
        self.start_pose = start_pose(truss, nominal, contraction)
        self.sim = Simulator(
            truss, self.channels, contraction=contraction, dtype=self.dtype, time_step=nominal.dt
        )
        self.sim_steps = round(self.period / self.time_step)
        V = truss.n_nodes
        self.start = np.zeros((num, V, 3))
        self.start[:] = self.start_pose
        self.goal = np.zeros((num, 2))
        self.t = np.zeros(num, dtype=np.int64)
        self.limit_s = np.zeros(num)
        self.distance = np.zeros(num)
        self.start_distance = np.zeros(num)
        self.returned = np.zeros(num)  # the episode's return so far, metres
        self.at_start = np.zeros(num, dtype=bool)  # the goal was within reach at the start
        self.active = np.zeros(num, dtype=bool)  # the slot plays an episode

    def start_episodes(self, slots: np.ndarray, episodes: list[GoalEpisode]) -> None:
        """Start `episodes` (one per slot of `slots`) in those slots."""
        idx = np.asarray(slots, dtype=np.int64).reshape(-1)
        if len(idx) != len(episodes):
            raise ValueError(f"{len(idx)} slots for {len(episodes)} episodes")
        if not len(idx):
            return
        w = [e.world for e in episodes]
        var = Variation(
            **{
                n: np.array([getattr(d, n) for d in w])
                for n in ("friction", "stiffness", "speed", "mass")
            }
        )
        starts = np.stack([place(self.start_pose, d.yaw_deg, d.offset_m) for d in w])
        self.sim.restart(idx, starts, var)
        self.start[idx] = self.sim.positions[idx]
        self.goal[idx] = np.array([e.goal for e in episodes], dtype=np.float64)
        d0, reached = goal_status(
            travel(self.truss, self.start[idx], self.start[idx]), self.goal[idx]
        )
        self.distance[idx] = d0
        self.start_distance[idx] = d0
        self.limit_s[idx] = [time_limit_s(d) for d in d0]
        self.at_start[idx] = reached
        self.t[idx] = 0
        self.returned[idx] = 0.0
        self.active[idx] = True

    def observe(self) -> np.ndarray:
        """Observations (B, D) float32 of every slot, the goal field last."""
        return build_observation(
            self.truss,
            self.sim.positions,
            self.sim.velocities,
            self.sim.valves,
            np.minimum(self.t / self.n_steps, 1.0),
            self.start,
            self.goal,
        )

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, Ended]:
        """Hold every slot's valve state for one control period; return the observations
        (B, D), the rewards (B,) (0 in idle slots) and the episodes that ended. An ended
        slot is idle until `start_episodes` gives it the next."""
        a = np.asarray(actions, dtype=np.int64).reshape(self.num)
        self.sim.set_valves(decode_actions(a, self.truss.n_channels))
        self.sim.advance(self.sim_steps)
        act = self.active
        self.t[act] += 1
        pos = self.sim.positions
        d, reached = goal_status(travel(self.truss, pos, self.start), self.goal)
        d = np.where(self.at_start, self.distance, d)  # a goal reached at the start: no walk
        reached = reached | self.at_start
        fallen = fallen_now(self.truss, self.start, pos, self.sim.z_min.T) & ~self.at_start
        reached &= ~fallen
        timed_out = self.t * self.period >= self.limit_s - 1e-9
        done = act & (reached | fallen | timed_out)
        reward = self.distance - d + REACH_BONUS_M * reached
        reward = np.where(fallen, -self.task.fall_penalty - self.returned, reward)
        reward = np.where(act, reward, 0.0)
        self.returned += reward
        self.distance = np.where(act, d, self.distance)
        ended = np.flatnonzero(done)
        time_s = np.where(self.at_start, 0.0, self.t * self.period)
        out = Ended(
            slots=ended,
            reached=reached[ended],
            fallen=fallen[ended],
            time_s=time_s[ended],
            start_distance_m=self.start_distance[ended].copy(),
            goal_distance_m=d[ended],
            steps=self.t[ended].copy(),
        )
        self.active[ended] = False
        self.at_start[ended] = False
        return self.observe(), (reward / self.return_scale).astype(np.float32), out

    def state(self) -> tuple:
        """The batch's mutable state (for `GotoVecEnv.get_state`)."""
        return (
            self.sim,
            self.start,
            self.goal,
            self.t,
            self.limit_s,
            self.distance,
            self.start_distance,
            self.returned,
            self.at_start,
            self.active,
        )

    def set_state(self, state: tuple) -> None:
        (
            self.sim,
            self.start,
            self.goal,
            self.t,
            self.limit_s,
            self.distance,
            self.start_distance,
            self.returned,
            self.at_start,
            self.active,
        ) = state


def goto_spaces(truss: Truss) -> tuple[gym.spaces.Box, gym.spaces.Discrete]:
    """Observation (`truss-obs/2` with the goal field) and action spaces of a goto env."""
    d = observation_size(truss, goal=True)
    obs = gym.spaces.Box(-np.inf, np.inf, shape=(d,), dtype=np.float32)
    return obs, gym.spaces.Discrete(1 << truss.n_channels)


class GotoVecEnv:
    """N goto envs of one design in one batched simulator (`StatefulVecEnv` protocol): each
    env's episode ends on its own and it starts the next at once (same-step autoreset),
    drawn from its own generator: a world from `config.ranges` when `config.randomize`
    (else the nominal world), then a goal."""

    def __init__(
        self,
        truss: Truss,
        channels: np.ndarray,
        task: Task,
        num_envs: int,
        config: EnvConfig,
        contraction: np.ndarray | None = None,
        seed: int = 0,
    ) -> None:
        self.core = GotoBatch(truss, channels, task, config, num_envs, contraction)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = goto_spaces(truss)
        self.rngs = [np.random.default_rng(s) for s in derive_env_seeds(seed, num_envs)]
        self._return = np.zeros(num_envs)

    @property
    def return_scale(self) -> float:
        """Multiply a return by this to get the task's score in metres."""
        return self.core.return_scale

    def _draw(self, slots: np.ndarray) -> None:
        ranges = self.core.config.ranges if self.core.config.randomize else None
        self.core.start_episodes(slots, [draw_goal_episode(self.rngs[i], ranges) for i in slots])

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """New episodes everywhere; a seed gives env i `default_rng(derive_env_seeds(seed)[i])`."""
        if seed is not None:
            self.rngs = [np.random.default_rng(s) for s in derive_env_seeds(seed, self.num_envs)]
        self._return[:] = 0.0
        self._draw(np.arange(self.num_envs))
        return self.core.observe(), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control period for every env; an env whose episode ended starts its next."""
        n = self.num_envs
        actions = check_actions(actions, n)
        obs, reward, ended = self.core.step(actions)
        self._return += reward
        done = np.zeros(n, dtype=bool)
        done[ended.slots] = True
        info: dict[str, Any] = {
            "final_obs": np.where(done[:, None], obs, 0.0).astype(np.float32),
            "_final_obs": done.copy(),
            "episode_return": np.where(done, self._return, 0.0),
            "episode_length": np.zeros(n, dtype=np.int64),
            "ended": ended,
        }
        info["episode_length"][ended.slots] = ended.steps
        self._return[done] = 0.0
        if done.any():
            self._draw(ended.slots)
            obs = self.core.observe()
        return obs, reward, done, np.zeros(n, dtype=bool), info

    def get_state(self) -> bytes:
        """Snapshot of the batch, the generators and the return accumulators."""
        return pickle.dumps((self.num_envs, self.core.state(), self.rngs, self._return))

    def set_state(self, state: bytes) -> None:
        """Restore a `get_state` snapshot (trusted data: it is unpickled)."""
        num, core, rngs, ret = pickle.loads(state)
        if num != self.num_envs:
            raise ValueError(f"state holds {num} envs, this GotoVecEnv has {self.num_envs}")
        self.core.set_state(core)
        self.rngs, self._return = rngs, ret

    def close(self) -> None:
        """Nothing to release."""


@dataclass
class GotoResults:
    """Outcomes of a list of goto episodes (each (n,), in the list's order), and, when asked
    for, every step: the observation, the action taken, the label and the reward."""

    reached: np.ndarray
    fallen: np.ndarray
    time_s: np.ndarray
    start_distance_m: np.ndarray
    goal_distance_m: np.ndarray
    steps: np.ndarray
    transitions: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def success(self) -> np.ndarray:
        """Reached without falling (`Task.met` of the goto measures)."""
        return self.reached & ~self.fallen

    def measures(self) -> dict[str, np.ndarray]:
        """The episodes as the goto task's measures (`codesign.tasks.goto_task`)."""
        return {
            "start_distance_m": self.start_distance_m,
            "goal_distance_m": self.goal_distance_m,
            "reached": self.reached,
            "reach_s": np.where(self.reached, self.time_s, np.nan),
            "fallen": self.fallen,
        }


Act = Callable[[np.ndarray], np.ndarray]
"""A controller: observations (B, D) -> actions (B,)."""


def play_goto(
    design: Design,
    task: Task,
    config: EnvConfig,
    episodes: list[GoalEpisode],
    act: Act,
    slots: int = 32,
    label: Act | None = None,
    progress: Callable[[int, int], None] = lambda done, total: None,
) -> GotoResults:
    """Play `episodes` on `design` to their ends with controller `act`, `slots` at a time in one batch
    (a slot starts the next episode of the list when its own ends). With `label` (another
    controller, an expert), every step's observation, the action `act` took, `label`'s
    action there and the reward are kept (`GotoResults.transitions`: obs (N, D), action,
    label, reward, episode (N,)); `progress(ended, total)` is called as episodes end."""
    n = len(episodes)
    slots = max(1, min(slots, n))
    cmap = design.channel_map
    core = GotoBatch(design.truss, cmap.channels, task, config, slots, cmap.contraction)
    out = {k: np.zeros(n) for k in ("time_s", "start_distance_m", "goal_distance_m")}
    reached, fallen, steps = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, np.int64)
    playing = np.full(slots, -1, dtype=np.int64)  # episode index per slot
    core.start_episodes(np.arange(slots), episodes[:slots])
    playing[:] = np.arange(slots)
    queued = slots
    rows: dict[str, list[np.ndarray]] = {
        k: [] for k in ("obs", "action", "label", "reward", "episode")
    }
    ended_count = 0
    obs = core.observe()
    while core.active.any():
        a = np.asarray(act(obs), dtype=np.int64)
        a = np.where(core.active, a, 0)  # idle slots stay vented
        live = np.flatnonzero(core.active)
        if label is not None:
            rows["obs"].append(obs[live])
            rows["action"].append(a[live])
            rows["label"].append(np.asarray(label(obs[live]), dtype=np.int64))
            rows["episode"].append(playing[live])
        obs, reward, ended = core.step(a)
        if label is not None:
            rows["reward"].append(reward[live])
        k = playing[ended.slots]
        reached[k], fallen[k], steps[k] = ended.reached, ended.fallen, ended.steps
        for key in out:
            out[key][k] = getattr(ended, key)
        ended_count += len(k)
        if len(k):
            progress(ended_count, n)
        nxt = np.arange(queued, min(queued + len(ended.slots), n))
        if len(nxt):
            core.start_episodes(ended.slots[: len(nxt)], [episodes[i] for i in nxt])
            playing[ended.slots[: len(nxt)]] = nxt
            queued += len(nxt)
            obs = core.observe()
    trans = {k: np.concatenate(v) for k, v in rows.items()} if label is not None else {}
    return GotoResults(
        reached=reached,
        fallen=fallen,
        time_s=out["time_s"],
        start_distance_m=out["start_distance_m"],
        goal_distance_m=out["goal_distance_m"],
        steps=steps,
        transitions=trans,
    )


def band_table(
    results: dict[str, GotoResults], bands: tuple[float, ...] = DISTANCE_BANDS_M
) -> list[dict]:
    """Success and mean time to reach by band of the goal's distance, per controller: rows
    {"band": (lo, hi), "goals": n, name: {"success": fraction, "mean_time_s": mean over the
    successes (nan when none)}}; the last row is every goal."""
    first = next(iter(results.values()))
    dist = first.start_distance_m
    edges = [(bands[i], bands[i + 1]) for i in range(len(bands) - 1)] + [(bands[0], bands[-1])]
    rows = []
    for k, (lo, hi) in enumerate(edges):
        last = k == len(edges) - 1
        inside = (dist >= lo) & ((dist <= hi) if last or hi == bands[-1] else (dist < hi))
        row: dict[str, Any] = {"band": (lo, hi), "goals": int(inside.sum()), "all": last}
        for name, r in results.items():
            ok = r.success[inside]
            times = r.time_s[inside][ok]
            row[name] = {
                "success": float(ok.mean()) if ok.size else math.nan,
                "mean_time_s": float(times.mean()) if times.size else math.nan,
            }
        rows.append(row)
    return rows


def format_band_table(task: Task, results: dict[str, GotoResults], where: str) -> str:
    """The goto evaluation as text: one line per distance band, success and mean time to
    reach of every controller in `results`; `where` says which episodes were played."""
    rows = band_table(results)
    names = list(results)
    head = f"{'distance (m)':<14}{'goals':>7}" + "".join(
        f"{n + ' success':>20}{n + ' mean time (s)':>24}" for n in names
    )
    lines = [
        f"task {task.name}: {task.description}",
        where,
        f"success: {task.goal}",
        head,
        "-" * len(head),
    ]
    for row in rows:
        lo, hi = row["band"]
        label = "all" if row["all"] else f"{lo:g}-{hi:g}"
        cells = ""
        for n in names:
            s, t = row[n]["success"], row[n]["mean_time_s"]
            cells += f"{'-' if math.isnan(s) else f'{s:.0%}':>20}"
            cells += f"{'-' if math.isnan(t) else f'{t:.0f}':>24}"
        lines.append(f"{label:<14}{row['goals']:>7}" + cells)
    falls = ", ".join(f"{n} {int(r.fallen.sum())}" for n, r in results.items())
    lines.append(f"falls: {falls}")
    return "\n".join(lines)
