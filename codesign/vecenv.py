"""The vector-environment interface the PPO trainer talks to, and an adapter for Gymnasium envs.

Contract (``VecEnv``), for N environments with flat observations of size D:

- ``reset(seed)`` -> ``(obs (N, D) float32, info)``; a non-None seed reseeds every sub-env with
  its own seed derived from it (``SeedSequence(seed).spawn(N)``), None continues their RNGs.
- ``step(actions (N,) int64)`` -> ``(obs, reward (N,) float32, terminated (N,) bool,
  truncated (N,) bool, info)`` with SAME-STEP autoreset: where an env is done
  (``terminated | truncated``) the returned ``obs`` row is already the first observation of its
  next episode; the last observation of the finished episode is in ``info["final_obs"]``
  (N, D), valid where the mask ``info["_final_obs"]`` (N,) is True, and the finished episode's
  undiscounted return and length are in ``info["episode_return"]`` / ``info["episode_length"]``
  (N,), valid where done.

A trainer that bootstraps must use ``info["final_obs"]`` for truncated envs: the returned
``obs`` belongs to a new episode. Optional ``get_state()`` / ``set_state()`` (``StatefulVecEnv``)
let a checkpoint capture the envs mid-episode so that a resumed run is exact.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np


@runtime_checkable
class VecEnv(Protocol):
    """N environments stepped together, with same-step autoreset (see the module docstring)."""

    num_envs: int
    single_observation_space: gym.Space
    single_action_space: gym.Space

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode in every env; return observations (N, D) float32 and info."""
        ...

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Apply one action per env; return obs, reward, terminated, truncated, info."""
        ...


@runtime_checkable
class StatefulVecEnv(VecEnv, Protocol):
    """A VecEnv whose complete state (physics, RNGs, episode counters) can be saved and restored."""

    def get_state(self) -> Any:
        """Return a picklable snapshot that does not change when the env steps on."""
        ...

    def set_state(self, state: Any) -> None:
        """Restore a snapshot taken by ``get_state``."""
        ...


def check_actions(actions: Any, num_envs: int) -> np.ndarray:
    """`actions` as an array of one action per env, refused with its shape when it is not."""
    actions = np.asarray(actions)
    if actions.shape != (num_envs,):
        raise ValueError(f"expected actions of shape ({num_envs},), got {actions.shape}")
    return actions


def derive_env_seeds(seed: int, num_envs: int) -> list[int]:
    """Per-env seeds from one seed: independent streams from ``SeedSequence.spawn``."""
    children = np.random.SeedSequence(seed).spawn(num_envs)
    return [int(child.generate_state(1, dtype=np.uint32)[0]) for child in children]


class GymVecEnv:
    """Steps a list of Gymnasium envs in-process and implements the ``VecEnv`` contract exactly.

    Observations must be 1-D ``Box`` spaces; every env must have the same spaces as the first.
    Per-env ``info`` dicts from Gymnasium are not passed through.
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]]) -> None:
        if len(env_fns) == 0:
            raise ValueError("GymVecEnv needs at least one env constructor")
        self.envs: list[gym.Env] = [fn() for fn in env_fns]
        self.num_envs = len(self.envs)
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        space = self.single_observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"GymVecEnv needs a 1-D Box observation space, got {space}")
        for i, env in enumerate(self.envs[1:], start=1):
            if env.observation_space != space or env.action_space != self.single_action_space:
                raise ValueError(f"env {i} has different spaces from env 0")
        self._obs_dim = int(space.shape[0])
        self._episode_return = np.zeros(self.num_envs, dtype=np.float64)
        self._episode_length = np.zeros(self.num_envs, dtype=np.int64)

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env; a seed gives env i the seed ``derive_env_seeds(seed, N)[i]``."""
        seeds: list[int | None] = (
            [None] * self.num_envs if seed is None else derive_env_seeds(seed, self.num_envs)
        )
        obs = np.empty((self.num_envs, self._obs_dim), dtype=np.float32)
        for i, (env, env_seed) in enumerate(zip(self.envs, seeds, strict=True)):
            obs[i], _ = env.reset(seed=env_seed)
        self._episode_return[:] = 0.0
        self._episode_length[:] = 0
        return obs, {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env once; done envs are reset at once (same-step autoreset)."""
        actions = check_actions(actions, self.num_envs)
        n, d = self.num_envs, self._obs_dim
        obs = np.empty((n, d), dtype=np.float32)
        reward = np.zeros(n, dtype=np.float32)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        final_obs = np.zeros((n, d), dtype=np.float32)
        episode_return = np.zeros(n, dtype=np.float64)
        episode_length = np.zeros(n, dtype=np.int64)
        for i, env in enumerate(self.envs):
            o, r, term, trunc, _ = env.step(int(actions[i]))
            reward[i], terminated[i], truncated[i] = r, term, trunc
            self._episode_return[i] += float(r)
            self._episode_length[i] += 1
            if term or trunc:
                final_obs[i] = o
                episode_return[i] = self._episode_return[i]
                episode_length[i] = self._episode_length[i]
                self._episode_return[i] = 0.0
                self._episode_length[i] = 0
                o, _ = env.reset()
            obs[i] = o
        done = terminated | truncated
        info = {
            "final_obs": final_obs,
            "_final_obs": done,
            "episode_return": episode_return,
            "episode_length": episode_length,
        }
        return obs, reward, terminated, truncated, info

    def get_state(self) -> bytes:
        """Snapshot of every env (physics and RNG) and the running episode counters."""
        return pickle.dumps((self.envs, self._episode_return, self._episode_length))

    def set_state(self, state: bytes) -> None:
        """Restore a snapshot from ``get_state`` (trusted data: it is unpickled)."""
        envs, episode_return, episode_length = pickle.loads(state)
        if len(envs) != self.num_envs:
            raise ValueError(f"state holds {len(envs)} envs, this GymVecEnv has {self.num_envs}")
        self.close()
        self.envs = envs
        self._episode_return = episode_return
        self._episode_length = episode_length

    def close(self) -> None:
        """Close every env."""
        for env in self.envs:
            env.close()
