"""Held-out robustness of a design's open-loop sequences: every task in worlds the search
never saw.

The worlds are those of `truss-codesign evaluate` (`codesign.worlds.EVALUATION_RANGES`, one
generator per episode spawned from `seed` (`worlds.EVAL_SEED` by default), as `policy_eval.run_episodes` draws
them), and `held_out` plays each sequence as `evaluate` does, so its figures are the
evaluate command's open-loop column. A search draws its own worlds from another stream
(`worlds.draw_worlds`), never these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codesign.rollouts import RECORD_EVERY_S, simulate_task
from codesign.tasks import get_task
from codesign.worlds import (
    EVAL_SEED,
    EVAL_WORLDS,
    EVALUATION_RANGES,
    NOMINAL,
    EpisodeDraw,
    draw_episode,
)
from export.design_files import ChannelMap, Sequence
from sim.truss import Truss


@dataclass(frozen=True)
class HeldOut:
    """One task's open-loop outcome over the held-out worlds and in the nominal one."""

    task: str
    worlds: int
    falls: int
    met: int  # worlds in which the task's goal (`Task.met`) is reached
    nominal_met: bool
    nominal_objective: float
    forward_mean_m: float  # the walk's travel (forward only; nan otherwise)
    forward_nominal_m: float


def held_out_worlds(n: int = EVAL_WORLDS, seed: int = EVAL_SEED):
    """The n worlds of `evaluate` for `seed`."""
    seqs = np.random.SeedSequence(seed).spawn(n)
    return tuple(draw_episode(np.random.default_rng(s), EVALUATION_RANGES) for s in seqs)


def held_out(
    truss: Truss,
    cmap: ChannelMap,
    sequences: dict[str, Sequence],
    n: int = EVAL_WORLDS,
    seed: int = EVAL_SEED,
) -> list[HeldOut]:
    """Each task of `sequences` played open loop as deployed, in the nominal world and in n
    held-out worlds, all in one simulator call per task (float64): `evaluate`'s open-loop
    figures."""
    return played_in(truss, cmap, sequences, held_out_worlds(n, seed), deployed=True)


def played_in(
    truss: Truss,
    cmap: ChannelMap,
    sequences: dict[str, Sequence],
    worlds: tuple[EpisodeDraw, ...],
    deployed: bool = False,
) -> list[HeldOut]:
    """Each task of `sequences` played open loop in the nominal world and in `worlds` (the
    perturbed ones), all in one simulator call per task (float64). A task that stops (the
    turn) ends at its sequence's stop, as the search scores it, or with `deployed` plays on
    to its time limit holding the last row, as `evaluate` and a policy's episode play it: in a slow
    world a held row's strokes go on after the stop (`Task.played_seconds`)."""
    n = len(worlds)
    out = []
    con = None if cmap.contraction is None else cmap.contraction[None]
    for name, seq in sequences.items():
        task = get_task(name)
        seconds = task.played_seconds(seq.seconds) if deployed else seq.seconds
        pattern = seq.pattern
        if seconds > seq.seconds:  # the stop, then its row held
            pattern = pattern[seq.rows_played(int(np.ceil(seconds / seq.step_seconds - 1e-9)))]
        traj = simulate_task(
            truss,
            cmap.channels[None],
            pattern[None],
            seconds,
            con,
            dtype=np.float64,
            record_every_s=RECORD_EVERY_S,
            worlds=(NOMINAL, *worlds),
        )
        m = task.measure(truss, traj)
        obj = np.where(m["fallen"], -task.fall_penalty, m["score"])
        met = task.met(m)
        fwd = np.asarray(m["forward_m"]) if name == "forward" else np.full(n + 1, np.nan)
        out.append(
            HeldOut(
                name,
                n,
                int(np.asarray(m["fallen"])[1:].sum()),
                int(met[1:].sum()),
                bool(met[0]),
                float(obj[0]),
                float(fwd[1:].mean()),
                float(fwd[0]),
            )
        )
    return out
