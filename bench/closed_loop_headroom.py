"""How much a closed loop could gain over a design's gait sequences: hand-written probes and
oracles that bound what a policy built on the sequence can reach.

    python -m bench.closed_loop_headroom [DIR]          (default examples/table_design)

Everything plays on `evaluate`'s 50 perturbed worlds (same seed, random yaw and offset,
friction +-30 %, actuator speed +-20 %), in float64 as `train` plays, at 1 s control
periods, in episodes of the policy's length (`design_folder.env_config`: the turn's 60 s
time limit), and prints each task's goal share (`Task.met`) or the objective as mean +-
std. None of these is a policy: the probes read only what a policy observes (the heading,
the elapsed time), the oracles know the world, and both show whether reacting pays at all
and how far it can go.

- turn_left: the sequence (it stops, then holds its last row); the sequence looped until the
  heading passes `STOP_DEG`, then its valve state held; the same stop predicted from the
  nominal world (`predicted_stop`); and the oracle that stops every world at its best second
  (the ceiling of every policy that plays the sequence and then holds).
- forward: each sequence row held 2, 3 (the sequence's own step), 4 or 5 s, and the best
  of those per world (an oracle that knows the world's speed); then, in the nominal world,
  every timing of the rows (1-5 s each) against the sequence's.
"""

from __future__ import annotations

import dataclasses
import itertools
import sys

import numpy as np

from codesign.design_folder import Design, env_config, load_design, open_loop_actions
from codesign.env import TrussBatch
from codesign.tasks import get_task
from codesign.worlds import EVAL_SEED, EVAL_WORLDS, EVALUATION_RANGES
from sim.observation import encode_valves, observation_layout

STOP_DEG = 85.0  # the heading at which the plain probe stops turning
PREDICTED_MARGIN_DEG = 6.0  # the predicted stop aims this far below the target
PERIOD_S = 1.0


def _batch(design: Design, task_name: str, worlds: list[int] | None, copies: int = 1) -> TrussBatch:
    """A batch of episodes: evaluate's world w for each w of `worlds`, or (None) `copies`
    of the nominal world."""
    task = get_task(task_name)
    randomize = worlds is not None
    cfg = env_config(design, task, randomize, ranges=EVALUATION_RANGES, control_period_s=PERIOD_S)
    num = len(worlds) if randomize else copies
    core = TrussBatch(
        design.truss, design.channel_map.channels, task, cfg, num, design.channel_map.contraction
    )
    seeds = np.random.SeedSequence(EVAL_SEED).spawn(EVAL_WORLDS)
    core.reset([np.random.default_rng(seeds[w] if randomize else 0) for w in worlds or [0] * num])
    return core


def _looped(design: Design, task: str, n_steps: int, periods_per_row: int) -> np.ndarray:
    """Actions (n_steps,) that loop the sequence's rows for the whole episode, each held
    that many periods."""
    seq = dataclasses.replace(
        design.sequence(task), seconds=n_steps * PERIOD_S, step_seconds=periods_per_row * PERIOD_S
    )
    return open_loop_actions(seq, n_steps, PERIOD_S)


def _heading_deg(design: Design, obs: np.ndarray) -> np.ndarray:
    (f,) = [f for f in observation_layout(design.truss)["fields"] if f["name"] == "heading"]
    h = int(f["offset"])
    return np.degrees(np.arctan2(obs[:, h + 1], obs[:, h]))


def _play(core: TrussBatch, choose) -> dict:
    """Play `choose(t, obs) -> actions (B,) or one for all` to the episode's end; the task's
    measures."""
    obs, done = core.observe(), False
    while not done:
        obs, _, done = core.step(np.broadcast_to(choose(core.t, obs), (core.num,)))
    m = core.task.measure(core.truss, core.trajectory())
    m["met"] = core.task.met(m)
    return m


def turn_probes(design: Design) -> dict[str, np.ndarray]:
    """Goal met (50,) per world for the turn's sequence, stop rules and stop oracle."""
    per_row = round(design.sequence("turn_left").step_seconds / PERIOD_S)
    worlds = list(range(EVAL_WORLDS))
    out = {}
    core = _batch(design, "turn_left", worlds)
    seq = open_loop_actions(design.sequence("turn_left"), core.n_steps, PERIOD_S)
    out["the sequence (stops, holds its last row)"] = _play(core, lambda t, o: seq[t])["met"]
    loop = _looped(design, "turn_left", core.n_steps, per_row)

    def stop_when(rule):
        """Loop the rows until `rule(t, obs)`; from then on hold the row it was playing."""
        never = core.n_steps + 1
        stop = np.full(core.num, never)

        def choose(t, obs):
            stop[(stop == never) & rule(t, obs)] = t
            return loop[np.minimum(t, stop - 1)]

        return choose

    core = _batch(design, "turn_left", worlds)
    rule = stop_when(lambda t, obs: _heading_deg(design, obs) >= STOP_DEG)
    out[f"looped, stopped at {STOP_DEG:g} deg"] = _play(core, rule)["met"]

    # the nominal world: heading at each step, and the heading it ends at when stopped there
    n = core.n_steps
    nominal = _batch(design, "turn_left", None)
    along = []

    def record(t, obs):
        along.append(_heading_deg(design, obs)[0])
        return loop[t]

    _play(nominal, record)
    stopped_at = _batch(design, "turn_left", None, copies=n)  # copy s stops at step s
    held = np.maximum(np.arange(n) - 1, 0)
    ends = _play(stopped_at, lambda t, obs: loop[np.minimum(t, held)])["heading_deg"]
    h_nom, still = np.array(along), ends - np.array(along)

    def predicted(t, obs):  # the nominal rotation still to come, scaled by this world's pace
        h = _heading_deg(design, obs)
        pace = np.clip(h / max(h_nom[t], 1e-6), 0.3, 2.0)
        return (t >= per_row) & (h + still[t] * pace >= 90.0 - PREDICTED_MARGIN_DEG)

    core = _batch(design, "turn_left", worlds)
    out[f"looped, predicted stop ({PREDICTED_MARGIN_DEG:g} deg short)"] = _play(
        core, stop_when(predicted)
    )["met"]

    stops = np.arange(per_row, n)
    core = _batch(design, "turn_left", worlds * len(stops))
    at = np.repeat(stops, EVAL_WORLDS)
    met = _play(core, lambda t, obs: loop[np.minimum(t, at - 1)])["met"].reshape(len(stops), -1)
    out["oracle: each world stopped at its best second"] = met.any(axis=0)
    return out


def forward_timing(design: Design) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """Forward objectives (50,) per row time (s), and the worlds' actuator speeds."""
    runs = {}
    for k in (2, 3, 4, 5):
        core = _batch(design, "forward", list(range(EVAL_WORLDS)))
        acts = _looped(design, "forward", core.n_steps, k)
        runs[k] = core.task.objective(design.truss, _trajectory(core, acts))
    return runs, np.array([d.speed for d in core.draws])


def _trajectory(core: TrussBatch, acts: np.ndarray):
    """Play actions (n_steps,) in every episode, or (B, n_steps) one row each; the trajectory."""
    _play(core, lambda t, obs: acts[..., t])
    return core.trajectory()


def forward_row_timings(design: Design) -> tuple[tuple[int, ...], float, float]:
    """In the nominal world: the best timing of the forward rows (1-5 s each) and its
    objective, against the sequence's."""
    pattern = design.sequence("forward").pattern
    step = round(design.sequence("forward").step_seconds / PERIOD_S)
    timings = list(itertools.product(range(1, 6), repeat=len(pattern)))
    core = _batch(design, "forward", None, copies=len(timings))
    acts = np.empty((len(timings), core.n_steps), dtype=np.int64)
    for j, timing in enumerate(timings):
        rows = np.repeat(np.arange(len(pattern)), timing)
        acts[j] = encode_valves(pattern[np.resize(rows, core.n_steps)])
    obj = core.task.objective(design.truss, _trajectory(core, acts))
    best = int(np.argmax(obj))
    return timings[best], float(obj[best]), float(obj[timings.index((step,) * len(pattern))])


def main(argv: list[str]) -> int:
    design = load_design(argv[0] if argv else "examples/table_design")
    print("turn_left, 60 s: worlds within 10 deg of 90 with the tabletop level")
    for name, met in turn_probes(design).items():
        print(f"  {name:48s} {met.mean():.0%}")
    print("forward (m), each row held k s:")
    runs, speed = forward_timing(design)
    for k, r in runs.items():
        print(f"  k = {k}              {r.mean():.4g} +- {r.std():.3g}")
    best = np.max(np.stack(list(runs.values())), axis=0)
    print(f"  best k per world   {best.mean():.4g} +- {best.std():.3g}")
    print(
        f"  correlation of the sequence's distance with actuator speed "
        f"{np.corrcoef(speed, runs[3])[0, 1]:.2f}"
    )
    timing, obj, seq = forward_row_timings(design)
    print(
        f"  nominal world, best row timing of 1-5 s each: {timing} s, {obj:.4g} m "
        f"(the sequence's {seq:.4g} m)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
