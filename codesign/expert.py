"""A rollout expert: the GA sequence, paused, stopped early or played on where a look ahead in
the (known) world says so.

The warm start of `truss-codesign train` imitates it instead of the plain sequence for gaits
(`train --expert rollout`). It is the rollout algorithm of approximate dynamic programming
with the open-loop sequence as the base policy, played in training worlds whose physics it
knows (a privileged teacher the student policy, which only sees its observation, is
distilled from):

- Every `decide_every` control steps (the sequence's step, so a decision lasts as long as a
  sequence row) the expert tries its plans in the same world, each to the episode's end,
  and keeps the one with the best final objective: the sequence's next row and then the rest
  of the sequence; a pause (the state it is holding for the decision interval) and then the
  rest of the sequence; and, for a task whose sequence stops (`Task.stops`: a turn), a stop
  (the state it is holding, to the episode's end). A pause stops the sequence's clock: the
  row it held back comes after it, so a pause lets a stroke finish in a world slower than
  the nominal one, and the sequence's last rows drop off the episode's end (a sequence that
  stops before the episode ends, as a turn's does, holds its last row there: the pause
  spends that slack). A stop ends the sequence early, where a world faster than the nominal
  one has already turned far enough. Once the sequence has stopped, the sequence's choice is
  to hold, and the first plan plays one more interval of its rows (looped) before holding: a
  slow world's turn goes on to its target. A plan other than the sequence's own must beat
  it by `margin` (objective units) to be taken, so that numerical ties never become labels.
- Because the sequence is always a candidate, the expert's objective is never below the
  sequence's in any world it plays (deterministic physics); `rollout_expert` reports both.
- Every plan plays the sequence's rows or holds: an expert that also flips single channels
  plays its own worlds better, but its choices depend on the world more than on anything
  the student sees, and its student does worse than the sequence (docs/experiments.md).
- Cost: per world and decision, two rollouts of the rest of the episode (three with the
  stop), all worlds in one batched simulator per decision. A walk has no stop: standing
  still would beat its sequence in every world where the sequence goes backwards, and the
  student cannot see which worlds those are.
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
    """Decisions where the expert's action differs from the sequence's (a pause or a stop
    while the sequence plays, a row more once it has stopped)."""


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
    played: int | None = None,
) -> ExpertEpisodes:
    """Play the rollout expert over the sequence's actions `base` (T,), its rows looped for
    the whole episode, of which the sequence plays the first `played` (None: all) and then
    holds, in one world per generator of `rngs` (drawn as an env with `config` would),
    deciding every `decide_every` steps; `progress(t, T)` is called before each decision.
    See the module docstring."""
    if decide_every < 1:
        raise ValueError(f"decide_every must be >= 1, got {decide_every}")
    k = 3 if task.stops else 2  # plans per decision: the sequence's row, a pause, a stop
    w = len(rngs)
    cfg = dataclasses.replace(config, reward="terminal")
    core = TrussBatch(truss, channels, task, cfg, w * k, contraction)
    obs = core.reset([copy.deepcopy(g) for g in rngs for _ in range(k)])  # k copies per world
    t_max = core.n_steps
    if len(base) < t_max:
        raise ValueError(f"base has {len(base)} actions, the episode {t_max} steps")
    played = t_max if played is None else int(played)
    seen, acts, phis = [obs[::k]], [], [np.zeros(w)]
    current = np.zeros(w, dtype=np.int64)
    clock = np.zeros(w, dtype=np.int64)  # each world's position in `base` (behind t by its pauses)
    sequence_obj = None
    deviations = 0
    for t in range(t_max):
        if t % decide_every == 0:
            progress(t, t_max)
            end = min(t + decide_every, t_max)
            # Each candidate holds its state until `hold`, then plays `base` from the clock
            # until it reaches `stop`, then holds the last row it played. 0: the next row, then
            # the sequence to its end (past its end: one decision's rows more); 1: a pause
            # until `end`, then the sequence to its end; 2: a stop, holding to the episode end.
            c = np.repeat(clock, k)
            kind = np.tile(np.arange(k), w)
            hold = np.choose(kind, [t, end, t_max][:k])
            stop = np.where(kind == 0, np.maximum(played, c + (end - t)), np.maximum(played, c))
            last = np.repeat(current, k)
            trial = copy.deepcopy(core)
            for u in range(t, t_max):
                pos = c + (u - hold)
                plays = (u >= hold) & (pos < stop)
                last = np.where(plays, base[np.minimum(pos, t_max - 1)], last)
                trial.step(last)
            score = task.objective(truss, trial.trajectory()).reshape(w, k)
            if sequence_obj is None:
                sequence_obj = score[:, 0].copy()
            # The sequence's own choice: its next row while it plays, a hold once it stops
            # (plan 1 then holds for good, as plan 2 does).
            own = np.where(clock < played, 0, 1)
            best = np.argmax(score, axis=1)
            beats = score[np.arange(w), best] > score[np.arange(w), own] + margin
            choice = np.where(beats, best, own)
            differs = current != base[clock]
            hold_now = (choice != 0) & differs
            deviations += int((((choice == 0) != (own == 0)) & differs).sum())
        chosen = np.where(hold_now, current, base[clock])
        clock = clock + ~hold_now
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
