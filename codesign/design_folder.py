"""A GA result folder as training and evaluation read it: the design, its env, its sequences'
actions.

- The control period is the GA sequence's step duration unless a caller asks for a period
  that divides it, so the open-loop sequence is one particular policy of the same env:
  action t = its row t (looped for the sequence's seconds), `open_loop_actions`.
- The simulator runs in float64 for training and evaluation, as the search and the replays
  do: a gait that float32 rounding tips off its course (a mirror-symmetric walk is an
  unstable balance in yaw) is then trained on as the search found it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from codesign.env import EnvConfig
from codesign.tasks import Task
from export.design_files import ChannelMap, Sequence, load_design_channels, load_sequences
from sim.errors import SettingError
from sim.observation import encode_valves
from sim.truss import Truss


@dataclass
class Design:
    """A GA result folder: truss, channel map (and its JSON document) and sequences."""

    folder: Path
    truss: Truss
    channel_map: ChannelMap
    channel_doc: dict[str, Any]
    sequences: dict[str, Sequence]

    def sequence(self, task: str) -> Sequence:
        """The open-loop sequence of `task`, with an error listing the ones the folder has."""
        if task not in self.sequences:
            raise SettingError(
                f"{self.folder / 'sequences.json'} has no sequence for task {task!r} "
                f"(has: {', '.join(self.sequences)})"
            )
        return self.sequences[task]


def load_design(folder: str | Path, truss_path: str | None = None) -> Design:
    """Read DIR/channels.json and DIR/sequences.json, validated against their truss: DIR's
    truss.json unless `truss_path` overrides it (`export.design_files.find_truss`)."""
    folder = Path(folder)
    truss, cmap, doc = load_design_channels(folder, truss_path)
    seqs = load_sequences(folder / "sequences.json", truss, cmap)
    return Design(folder, truss, cmap, doc, seqs)


def env_config(design: Design, task: Task, randomize: bool, **overrides: Any) -> EnvConfig:
    """The env of a design's task: control period = the sequence's step, episodes as long as
    the sequence plays, or for a task that stops (a turn) as long as the task's time limit
    (`Task.time_limit_s`: a policy in a slow world may need longer than the sequence),
    float64 physics (`EnvConfig`'s)."""
    seq = design.sequence(task.name)
    base = dict(
        control_period_s=seq.step_seconds,
        episode_seconds=task.played_seconds(seq.seconds),
        randomize=randomize,
    )
    return EnvConfig(**{**base, **overrides})


def open_loop_actions(seq: Sequence, n_steps: int, period: float | None = None) -> np.ndarray:
    """Action integers (n_steps,) that replay the sequence, looping its rows for its
    `seconds` and then holding the last row played (a turn's sequence stops before its
    policy's episode ends), at a control period that divides the sequence's step (default:
    the step itself)."""
    per_row = rows_per_step(period or seq.step_seconds, seq.step_seconds)
    return encode_valves(seq.pattern[seq.rows_played(n_steps, per_row)])


def rows_per_step(period: float, step_seconds: float) -> int:
    """Control steps per sequence row; refuses a control period that does not divide the
    sequence step, because the warm start, the anchor and the closing rollouts all replay
    the sequence at that period."""
    per_row = step_seconds / period
    if abs(per_row - round(per_row)) > 1e-9 or round(per_row) < 1:
        raise SettingError(
            f"control period {period:g} s does not divide the sequence step {step_seconds:g} s"
        )
    return round(per_row)
