"""Gymnasium environments of one truss design and one task: `TrussEnv` and `TrussVecEnv`.

One env step holds a valve state (the action, `Discrete(2**C)`, bit i = channel i, see
`sim.observation`) for one control period, the GA's step duration by default, then returns the
`sim.observation` vector. Episodes last the task's `seconds` (a whole number of control
periods) and always end `terminated` (the end is part of the task: progress is observed).

The task measures read frames every `MEASURE_EVERY_S` (0.25 s, as the GA's rollouts: the largest
tilt and heading drift over the rollout count) and at the end, whatever the control period.

Reward. The paper pays the task objective once, at the end (`reward="terminal"`). The default
`reward="shaped"` pays its increments instead: r_t = Phi(t+1) - Phi(t) with Phi(t) the task's
objective of the trajectory so far (Phi(0) = 0), so the undiscounted return still equals the
terminal objective exactly and only the credit assignment changes (potential-based shaping).
Rewards are divided by the task's fall penalty so every task's return lies near [-1, 1]; the
`return_scale` attribute converts back to the task's units. Measured against terminal-only in
the README of `truss-codesign train`'s note.

Domain randomisation (`EnvConfig.randomize`) draws, per env and per episode, friction,
stiffness, actuator speed and mass multipliers, a start yaw and a start offset from the ranges
of `Randomization`. Every episode starts from the nominal standing pose (`start_pose`), turned and
moved; the time step is pinned to the nominal one so that randomised and nominal runs, and
batched and single runs, take the same steps.

`TrussVecEnv` steps N envs through one batched `Simulator` call per control period and
implements `codesign.vecenv.StatefulVecEnv`. All episodes have the same length, so all N envs
end together and are reset together (same-step autoreset).
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from codesign.tasks import Task, top_tilt_deg
from codesign.vecenv import check_actions, derive_env_seeds
from codesign.worlds import (
    EpisodeDraw,
    Randomization,
    draw_episode,
    place,
)
from sim.engine import Simulator, Trajectory, Variation, settled_start
from sim.errors import SettingError
from sim.observation import build_observation, decode_actions, observation_size
from sim.truss import Truss

REWARDS = ("terminal", "shaped")
SETTLE_SECONDS = 3.0  # as long as `settled_start` lets the standing truss settle
MEASURE_EVERY_S = 0.25  # frame interval the task measures read, as the GA's rollouts


@dataclass(frozen=True)
class EnvConfig:
    """Settings of a truss env."""

    control_period_s: float | None = None
    """Seconds one action is held; None = the truss's step duration."""
    episode_seconds: float | None = None
    """Episode length; None = the task's `seconds`. Rounded to whole control periods."""
    reward: str = "shaped"
    """"shaped" (objective increments) or "terminal" (objective at the end only)."""
    randomize: bool = False
    """Draw physics multipliers and start pose from `ranges` every episode."""
    ranges: Randomization = field(default_factory=Randomization)
    """Randomisation ranges (used when `randomize`)."""
    dtype: str = "float64"
    """Floating type of the simulator state."""


def start_pose(truss: Truss, sim: Simulator, contraction: np.ndarray | None) -> np.ndarray:
    """Standing pose (V, 3) episodes start from: the cached settled pose, or, with contraction
    settings (vented lengths that differ from the build), the design settled on its own."""
    if contraction is None:
        return settled_start(truss)
    sim.reset()
    sim.run(SETTLE_SECONDS)
    return sim.positions[0]


class TrussBatch:
    """B episodes of one design and task stepped together: the shared core of both envs."""

    def __init__(
        self,
        truss: Truss,
        channels: np.ndarray,
        task: Task,
        config: EnvConfig,
        num: int,
        contraction: np.ndarray | None = None,
        record_every_s: float | None = None,
    ) -> None:
        if config.reward not in REWARDS:
            raise SettingError(f"reward must be one of {REWARDS}, got {config.reward!r}")
        config.ranges.validate()
        self.truss, self.task, self.config, self.num = truss, task, config, num
        self.channels = np.broadcast_to(np.asarray(channels, dtype=np.int64), (num, truss.n_beams))
        self.contraction = contraction
        self.period = float(config.control_period_s or truss.step_seconds)
        seconds = float(config.episode_seconds or task.seconds)
        self.n_steps = max(1, round(seconds / self.period))
        self.return_scale = float(task.fall_penalty)
        self.dtype = np.dtype(config.dtype).type
        nominal = Simulator(truss, self.channels[:1], contraction=contraction, dtype=self.dtype)
        self.time_step = nominal.dt
        self.start_pose = start_pose(truss, nominal, contraction)
        if config.randomize:
            r = config.ranges
            worst = Variation(stiffness=r.stiffness[1], mass=r.mass[0])
            Simulator(truss, self.channels[:1], variation=worst, time_step=self.time_step)
        self.sim = nominal
        self.draws: list[EpisodeDraw] = []
        self.t = 0
        self.frames: list[np.ndarray] = []
        self.frame_times: list[float] = []
        self.frame_valves: list[np.ndarray] = []
        self.frame_tilts: list[np.ndarray] = []  # the tabletop's tilt at each frame (B,)
        self.phi = np.zeros(num)
        self.record_every_s = record_every_s
        self.fine: list[tuple[float, np.ndarray, np.ndarray]] = []

    def reset(self, rngs: list[np.random.Generator]) -> np.ndarray:
        """Start new episodes (drawing from each env's generator); return observations (B, D)."""
        cfg = self.config
        self.draws = [draw_episode(g, cfg.ranges) if cfg.randomize else EpisodeDraw() for g in rngs]
        var = Variation(
            **{
                n: np.array([getattr(d, n) for d in self.draws])
                for n in ("friction", "stiffness", "speed", "mass")
            }
        )
        self.sim = Simulator(
            self.truss,
            self.channels,
            contraction=self.contraction,
            variation=var,
            dtype=self.dtype,
            time_step=self.time_step,
        )
        starts = np.stack([place(self.start_pose, d.yaw_deg, d.offset_m) for d in self.draws])
        self.sim.reset(starts)
        self.t = 0
        self.frames = [self.sim.positions]
        self.frame_times = [0.0]
        self.frame_valves = [self.sim.valves.copy()]
        self.frame_tilts = [self._tilt(self.frames[0])]
        self.phi = np.zeros(self.num)
        self.fine = [(0.0, self.frames[0], self.frame_valves[0])]
        return self.observe()

    def _tilt(self, frame: np.ndarray) -> np.ndarray:
        """The tabletop's tilt (B,) at `frame`, kept per frame so that measuring the episode
        after every step does not measure every earlier frame again."""
        return top_tilt_deg(self.truss, self.frames[0], frame[None])[0]

    def observe(self) -> np.ndarray:
        """Current observations (B, D) float32."""
        progress = np.full(self.num, self.t / self.n_steps)
        return build_observation(
            self.truss,
            self.sim.positions,
            self.sim.velocities,
            self.sim.valves,
            progress,
            self.frames[0],
        )

    def trajectory(self) -> Trajectory:
        """The episodes so far: frames every `MEASURE_EVERY_S` and at the episode's end.
        The actions come one control period at a time (a policy's, or a sequence's played
        step by step): no looped pattern, so no `cycle_s` and travel reads the last frame,
        for a policy and for the open-loop sequence it is compared with alike."""
        return Trajectory(
            times=np.array(self.frame_times),
            positions=np.stack(self.frames),
            valves=np.stack(self.frame_valves),
            z_min=self.sim.z_min.T.astype(np.float64),
            cycle_s=None,
            top_tilt_deg=np.stack(self.frame_tilts),
        )

    def fine_trajectory(self) -> Trajectory:
        """The episodes recorded every `record_every_s` (for viewing; needs that setting)."""
        if self.record_every_s is None:
            raise ValueError("this TrussBatch was made without record_every_s")
        return Trajectory(
            times=np.array([f[0] for f in self.fine]),
            positions=np.stack([f[1] for f in self.fine]),
            valves=np.stack([f[2] for f in self.fine]),
            z_min=self.sim.z_min.T.astype(np.float64),
            cycle_s=None,
        )

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """Hold the decoded valve states for one period; return obs, reward (B,), done."""
        a = np.asarray(actions, dtype=np.int64).reshape(self.num)
        self.sim.set_valves(decode_actions(a, self.truss.n_channels))
        dt = self.sim.dt
        total, every = round(self.period / dt), max(1, round(MEASURE_EVERY_S / dt))
        s0 = self.t * total
        s1 = s0 + total
        fine = max(1, round(self.record_every_s / dt)) if self.record_every_s else 0
        marks = {s1, *range(s0 - s0 % every + every, s1, every)}
        if fine:
            marks |= set(range(s0 - s0 % fine + fine, s1 + 1, fine))
        at = s0
        for mark in sorted(marks):
            self.sim.advance(mark - at)
            at = mark
            pos, valves = self.sim.positions, self.sim.valves.copy()
            if mark % every == 0 or (mark == s1 and self.t + 1 >= self.n_steps):
                self.frame_times.append(mark * dt)
                self.frames.append(pos)
                self.frame_valves.append(valves)
                self.frame_tilts.append(self._tilt(pos))
            if fine and (mark % fine == 0 or mark == s1):
                self.fine.append((mark * dt, pos, valves))
        self.t += 1
        done = self.t >= self.n_steps
        if done or self.config.reward == "shaped":
            phi = self.task.objective(self.truss, self.trajectory()) / self.return_scale
            reward = phi - self.phi
            self.phi = phi
        else:
            reward = np.zeros(self.num)
        return self.observe(), reward.astype(np.float32), done


def _spaces(truss: Truss) -> tuple[gym.spaces.Box, gym.spaces.Discrete]:
    d = observation_size(truss)
    obs = gym.spaces.Box(-np.inf, np.inf, shape=(d,), dtype=np.float32)
    return obs, gym.spaces.Discrete(1 << truss.n_channels)


class TrussEnv(gym.Env):
    """One truss design doing one task, Gymnasium API (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        truss: Truss,
        channels: np.ndarray,
        task: Task,
        config: EnvConfig | None = None,
        contraction: np.ndarray | None = None,
    ) -> None:
        self.core = TrussBatch(truss, channels, task, config or EnvConfig(), 1, contraction)
        self.observation_space, self.action_space = _spaces(truss)

    @property
    def return_scale(self) -> float:
        """Multiply a return by this to get the task's objective in its units."""
        return self.core.return_scale

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; `seed` reseeds the env's generator (`self.np_random`)."""
        super().reset(seed=seed)
        obs = self.core.reset([self.np_random])
        return obs[0], {"draw": self.core.draws[0]}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the valve state of `action` for one control period."""
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        obs, reward, done = self.core.step(np.array([int(action)]))
        return obs[0], float(reward[0]), done, False, {}


class TrussVecEnv:
    """N envs of one design and task in one batched simulator (`StatefulVecEnv` protocol)."""

    def __init__(
        self,
        truss: Truss,
        channels: np.ndarray,
        task: Task,
        num_envs: int,
        config: EnvConfig | None = None,
        contraction: np.ndarray | None = None,
        seed: int = 0,
    ) -> None:
        self.core = TrussBatch(truss, channels, task, config or EnvConfig(), num_envs, contraction)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(truss)
        self.rngs = [np.random.default_rng(s) for s in derive_env_seeds(seed, num_envs)]
        self._return = np.zeros(num_envs)

    @property
    def return_scale(self) -> float:
        """Multiply a return by this to get the task's objective in its units."""
        return self.core.return_scale

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """New episodes everywhere; a seed gives env i `default_rng(derive_env_seeds(seed)[i])`."""
        if seed is not None:
            self.rngs = [np.random.default_rng(s) for s in derive_env_seeds(seed, self.num_envs)]
        self._return[:] = 0.0
        return self.core.reset(self.rngs), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control period for every env, same-step autoreset at the (common) episode end."""
        n = self.num_envs
        actions = check_actions(actions, n)
        obs, reward, done = self.core.step(actions)
        self._return += reward
        mask = np.full(n, done)
        info: dict[str, Any] = {
            "final_obs": np.zeros_like(obs),
            "_final_obs": mask,
            "episode_return": np.zeros(n),
            "episode_length": np.zeros(n, dtype=np.int64),
        }
        if done:
            info["final_obs"] = obs
            info["episode_return"] = self._return.copy()
            info["episode_length"][:] = self.core.n_steps
            info["draws"] = list(self.core.draws)
            obs, _ = self.reset()
        return obs, reward, mask.copy(), np.zeros(n, dtype=bool), info

    def get_state(self) -> bytes:
        """Snapshot of the simulator, episode records, generators and return accumulators."""
        c = self.core
        mutable = (c.sim, c.draws, c.t, c.frames, c.frame_times, c.frame_valves, c.phi, c.fine)
        return pickle.dumps((self.num_envs, mutable, self.rngs, self._return))

    def set_state(self, state: bytes) -> None:
        """Restore a `get_state` snapshot (trusted data: it is unpickled)."""
        num, mutable, rngs, ret = pickle.loads(state)
        if num != self.num_envs:
            raise ValueError(f"state holds {num} envs, this TrussVecEnv has {self.num_envs}")
        c = self.core
        c.sim, c.draws, c.t, c.frames, c.frame_times, c.frame_valves, c.phi, c.fine = mutable
        c.frame_tilts = [c._tilt(f) for f in c.frames]  # a function of the frames alone
        self.rngs, self._return = rngs, ret

    def close(self) -> None:
        """Nothing to release."""
