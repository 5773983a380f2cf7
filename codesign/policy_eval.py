"""Batched, deterministic evaluation of policies and open-loop sequences on a design, and the
table `truss-codesign evaluate` prints.

A policy is evaluated by its argmax actions, as the exported policy acts. `evaluation` plays the
open-loop sequence and the policy in the same worlds: the nominal start, and `EVAL_WORLDS`
perturbed ones drawn from `EVAL_SEED` with `codesign.worlds.EVALUATION_RANGES` by default.
"""

from __future__ import annotations

import numpy as np
import torch

from codesign.design_folder import Design, env_config, open_loop_actions
from codesign.env import EnvConfig, TrussBatch
from codesign.policy_net import Agent
from codesign.tasks import Task, fell
from codesign.worlds import EVAL_SEED, EVAL_WORLDS, EVALUATION_RANGES


def run_episodes(
    design: Design,
    task: Task,
    cfg: EnvConfig,
    num: int,
    seed: int,
    policy: Agent | None,
    record_every_s: float | None = None,
) -> tuple[dict[str, np.ndarray], TrussBatch]:
    """Play `num` episodes in ONE batched simulator: the policy's argmax actions, or the
    open-loop sequence when `policy` is None. Returns the task's measures (num,) and the core
    (its trajectory, draws and fine frames)."""
    core = TrussBatch(
        design.truss,
        design.channel_map.channels,
        task,
        cfg,
        num,
        design.channel_map.contraction,
        record_every_s=record_every_s,
    )
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(num)]
    obs = core.reset(rngs)
    acts = open_loop_actions(design.sequence(task.name), core.n_steps, core.period)
    done = False
    while not done:
        if policy is None:
            a = np.full(num, acts[core.t])
        else:
            a = policy.act_deterministic(torch.as_tensor(obs)).numpy()
        obs, _, done = core.step(a)
    traj = core.trajectory()
    m = task.measure(design.truss, traj)
    m["objective"] = task.objective(design.truss, traj)
    return m, core


HEADLINE = {
    "forward": ("forward_m", "max_abs_heading_deg", "max_tilt_deg"),
    "turn_left": ("heading_deg", "turn_error_deg", "max_tilt_deg"),
    "lower": ("held_drop_m", "max_tilt_deg"),
    "tilt": ("tilt_deg", "tilt_error_deg"),
}


def evaluation(
    design: Design,
    task: Task,
    policy: Agent,
    control_period_s: float,
    episodes: int = EVAL_WORLDS,
    seed: int = EVAL_SEED,
) -> dict[str, dict[str, np.ndarray]]:
    """Measures of open-loop and policy, nominal (1 episode) and perturbed (`episodes` in one
    batch, the same worlds for both: random yaw and offset, friction +-30 %, speed +-20 %).
    The open-loop sequence is played at its own step, the policy at its control period."""
    out = {}
    for who, pol, period in (("open-loop", None, None), ("policy", policy, control_period_s)):
        extra = {} if period is None else {"control_period_s": period}
        nominal = env_config(design, task, randomize=False, **extra)
        perturbed = env_config(design, task, randomize=True, ranges=EVALUATION_RANGES, **extra)
        out[f"{who} nominal"] = run_episodes(design, task, nominal, 1, seed, pol)[0]
        out[f"{who} perturbed"] = run_episodes(design, task, perturbed, episodes, seed, pol)[0]
    return out


def format_table(task: Task, results: dict[str, dict[str, np.ndarray]], episodes: int) -> str:
    """One text table: rows = measures, columns = open-loop / policy, nominal / perturbed."""
    units = {
        "forward_m": "m",
        "heading_deg": "deg",
        "turn_error_deg": "deg",
        "held_drop_m": "m",
        "tilt_deg": "deg",
        "tilt_error_deg": "deg",
        "max_abs_heading_deg": "deg",
        "max_tilt_deg": "deg",
    }
    rows = [("objective", task.units), *((k, units[k]) for k in HEADLINE.get(task.name, ()))]
    cols = ["open-loop nominal", "policy nominal", "open-loop perturbed", "policy perturbed"]
    head = f"{'measure':<26}" + "".join(f"{c:>22}" for c in cols)
    lines = [
        f"task {task.name}: {task.description}",
        f"perturbed = {episodes} starts/worlds: random yaw and offset, friction +-30 %, "
        "actuator speed +-20 %; mean +- std",
        head,
        "-" * len(head),
    ]
    for key, unit in rows:
        cells = []
        for c in cols:
            v = np.asarray(results[c][key], dtype=np.float64)
            if "nominal" in c:
                fall = key == "objective" and bool(fell(task.name, v[0]))
                cells.append("fell" if fall else f"{v[0]:.4g}")  # a fall's penalty is no score
            else:
                cells.append(f"{v.mean():.4g} +- {v.std():.3g}")
        lines.append(f"{key + ' (' + unit + ')':<26}" + "".join(f"{x:>22}" for x in cells))
    met = [task.met(results[c]) for c in cols]
    shares = [
        ("met" if m[0] else "missed") if "nominal" in c else f"{m.mean():.0%}"
        for c, m in zip(cols, met, strict=True)
    ]
    lines.append(f"{'goal met':<26}" + "".join(f"{x:>22}" for x in shares))
    fallen = [int(np.asarray(results[c]["fallen"]).sum()) for c in cols]
    lines.append(f"{'fallen (count)':<26}" + "".join(f"{x:>22}" for x in fallen))
    return "\n".join(lines)
