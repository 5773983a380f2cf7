"""A rollout expert: the GA sequence, paused where a look ahead in the (known) world says so.

The warm start of `truss-codesign train` imitates it instead of the plain sequence for gaits
(`train --expert rollout`). It is the rollout algorithm of approximate dynamic programming
with the open-loop sequence as the base policy, played in training worlds whose physics it
knows (a privileged teacher the student policy, which only sees its observation, is
distilled from):

- Every `decide_every` control steps (the sequence's step, so a decision lasts as long as a
  sequence row) the expert tries two valve states for the next decision interval, the
  sequence's next row and the state it is holding (a pause), each followed by the rest of
  the sequence to the episode's end in the same world, and keeps the better final
  objective. A pause stops the sequence's clock: the row it held back comes after it, so a
  pause lets a stroke finish in a world slower than the nominal one, and the sequence's
  last rows drop off the episode's end (a sequence that stops before the episode ends, as a
  turn's does, holds its last row there: the pause spends that slack). A pause must beat
  the sequence's continuation by `margin` (objective units) to be taken, so that numerical
  ties never become labels.
- Because the sequence is always a candidate, the expert's objective is never below the
  sequence's in any world it plays (deterministic physics); `rollout_expert` reports both.
- Only pauses are candidates: an expert that also flips single channels plays its own worlds
  better, but its choices depend on the world more than on anything the student sees, and
  its student does worse than the sequence (docs/experiments.md).
- Cost: per world and decision, two rollouts of the rest of the episode, all worlds in one
  batched simulator per decision; about n_decisions + 1 episodes per world.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from codesign.env import EnvConfig, TrussBatch
from codesign.tasks import Task
from sim.truss import Truss


@dataclass
class ExpertEpisodes:
    """What the rollout expert did in W worlds over T control steps."""

    obs: np.ndarray
    """(T, W, D) observations before each action."""
    actions: np.ndarray
    """(T, W) the expert's actions."""
    returns_to_go: np.ndarray
    """(T, W) shaped returns-to-go, in units of the env's `return_scale`."""
    objective: np.ndarray
    """(W,) the expert's task objective per world."""
    sequence_objective: np.ndarray
    """(W,) the sequence's objective in the same worlds."""
    deviations: int
    """Decisions where the expert paused (held its state instead of the sequence's row)."""


def rollout_expert(
    truss: Truss,
    channels: np.ndarray,
    task: Task,
    config: EnvConfig,
    rngs: list[np.random.Generator],
    base: np.ndarray,
    decide_every: int,
    contraction: np.ndarray | None = None,
    margin: float = 0.0,
    progress: Callable[[int, int], None] = lambda t, t_max: None,
) -> ExpertEpisodes:
    """Play the rollout expert over the open-loop actions `base` (T,) in one world per
    generator of `rngs` (drawn as an env with `config` would), deciding every `decide_every`
    steps; `progress(t, T)` is called before each decision. See the module docstring."""
    if decide_every < 1:
        raise ValueError(f"decide_every must be >= 1, got {decide_every}")
    k = 2  # candidates per decision: the sequence's row, then the held state
    w = len(rngs)
    cfg = dataclasses.replace(config, reward="terminal")
    core = TrussBatch(truss, channels, task, cfg, w * k, contraction)
    obs = core.reset([copy.deepcopy(g) for g in rngs for _ in range(k)])  # k copies per world
    t_max = core.n_steps
    if len(base) < t_max:
        raise ValueError(f"base has {len(base)} actions, the episode {t_max} steps")
    seen, acts, phis = [obs[::k]], [], [np.zeros(w)]
    current = np.zeros(w, dtype=np.int64)
    clock = np.zeros(w, dtype=np.int64)  # each world's position in `base` (behind t by its pauses)
    sequence_obj = None
    deviations = 0
    for t in range(t_max):
        if t % decide_every == 0:
            progress(t, t_max)
            end = min(t + decide_every, t_max)
            # Candidate 0 plays the sequence from its clock on; candidate 1 holds its state
            # until `end`, then plays the sequence from the same clock.
            start = np.repeat(clock, k)
            holds = np.tile(np.arange(k) == 1, w)
            held = np.repeat(current, k)
            trial = copy.deepcopy(core)
            for u in range(t, t_max):
                if u < end:
                    trial.step(np.where(holds, held, base[start + (u - t)]))
                else:
                    trial.step(base[start + (u - t) - holds * (end - t)])
            score = task.objective(truss, trial.trajectory()).reshape(w, k)
            on_base = score[:, 0]
            if sequence_obj is None:
                sequence_obj = on_base.copy()
            pause = (score[:, 1] > on_base + margin) & (current != base[clock])
            deviations += int(pause.sum())
        chosen = np.where(pause, current, base[clock])
        clock = clock + ~pause
        obs, _, _ = core.step(np.repeat(chosen, k))
        acts.append(chosen.copy())
        current = chosen
        phis.append(task.objective(truss, _first_copies(core, k)))
        if t + 1 < t_max:
            seen.append(obs[::k])
    phi = np.stack(phis) / core.return_scale
    return ExpertEpisodes(
        obs=np.stack(seen),
        actions=np.stack(acts),
        returns_to_go=phi[-1][None] - phi[:-1],
        objective=phis[-1],
        sequence_objective=sequence_obj,
        deviations=deviations,
    )


def _first_copies(core: TrussBatch, k: int):
    """The trajectory so far of every world's first copy."""
    return core.trajectory().designs(slice(None, None, k))
