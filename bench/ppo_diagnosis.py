"""Why do PPO's updates fall below the warm start? Controlled runs from one warm start.

`python -m bench.ppo_diagnosis --task forward --updates 18 --variants default,ent0,...`
builds `truss-codesign train`'s env, anchor and validator on examples/table_design (seed 0,
randomised), plays the rollout expert once (its episodes are reused by every variant), and
for each variant warm-starts a fresh agent, then runs PPO updates with that variant's
settings, validating the argmax policy every `--every` updates on the 32 validation worlds.
Per update it prints the deterministic validation, the sampled policy's training return,
entropy, approx KL, clip fraction, explained variance and value loss, and writes them all
to `--out` (JSON), with wall and CPU time per variant. docs/experiments.md has the results.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import resource
import time
from pathlib import Path

import codesign.warm_start as ws
from codesign.commands.train import (
    GAIT_EXPERT,
    NUM_ENVS,
    POSE_EXPERT,
    default_control_period,
    default_ppo_config,
)
from codesign.design_folder import env_config, load_design
from codesign.env import TrussVecEnv
from codesign.policy_net import agent_factory
from codesign.ppo import Trainer
from codesign.tasks import get_task
from codesign.validation import Validator

VARIANTS = {  # name: (PPOConfig overrides of train's defaults, warm-start label smoothing)
    "default": ({}, ws.WARM_LABEL_SMOOTHING),  # train's defaults
    "ls0.1_ent0.01": ({"ent_coef": 0.01}, 0.1),  # the previous defaults
    "ls0.1_ent0": ({"ent_coef": 0.0}, 0.1),
}


def cpu_seconds() -> float:
    """CPU time of this process so far (user + system, all threads)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default="examples/table_design")
    ap.add_argument("--task", default="forward")
    ap.add_argument("--updates", type=int, default=18)
    ap.add_argument("--every", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--out", default="ppo_diagnosis.json")
    args = ap.parse_args()

    design = load_design(args.design)
    task = get_task(args.task)
    step = design.sequence(task.name).step_seconds
    period = default_control_period(step, task.pose)
    cfg = env_config(design, task, True, control_period_s=period)
    expert = POSE_EXPERT if task.pose else GAIT_EXPERT
    cached = {}
    play_expert = ws._rollout_expert_episodes

    def expert_once(*a, **k):  # the same expert episodes for every variant
        if "ex" not in cached:
            cached["ex"] = play_expert(*a, **k)
        return cached["ex"]

    ws._rollout_expert_episodes = expert_once
    results = {}
    warm_cache = {}
    for name in args.variants.split(","):
        overrides, smoothing = VARIANTS[name]
        wall0, cpu0 = time.perf_counter(), cpu_seconds()
        env = TrussVecEnv(
            design.truss,
            design.channel_map.channels,
            task,
            NUM_ENVS,
            cfg,
            design.channel_map.contraction,
            seed=args.seed,
        )
        n_steps = env.core.n_steps
        ppo = default_ppo_config(args.updates, args.seed, n_steps)
        ppo = dataclasses.replace(ppo, **overrides)
        anchor = ws.nominal_anchor(design, task, cfg, n_steps, period, 1.0)
        trainer = Trainer(env, ppo, agent_factory(anchor))
        path = Path(f"/tmp/ppo_diagnosis_{name}.best.pt")
        plan = ws.sequence_prior(design, task, n_steps, period)
        validator = Validator(design, task, period, args.seed, path, plan)
        seq_row = validator.validate_plan(trainer)
        if smoothing not in warm_cache:  # one fit per label smoothing, reused by its variants
            warm = ws.warm_start(
                trainer,
                env,
                design.sequence(task.name),
                design,
                task,
                expert,
                label_smoothing=smoothing,
            )
            warm_cache[smoothing] = (
                copy.deepcopy(trainer.agent.state_dict()),
                env.get_state(),
                trainer.next_obs.clone(),
                warm,
            )
        state, env_state, next_obs, warm = warm_cache[smoothing]
        trainer.agent.load_state_dict(state)
        env.set_state(env_state)
        trainer.next_obs = next_obs.clone()
        rows = [{"update": 0, **_val(validator(trainer.agent, 0, "warm start"))}]
        print(
            f"[{name}] sequence {seq_row['perturbed']:.4g}, warm start {rows[0]['perturbed']:.4g}"
        )
        scale = env.return_scale
        for _ in range(args.updates):
            s = trainer.train(1)[0]
            row = {
                "update": s.update,
                "train_return": s.mean_return * scale,
                "entropy": s.entropy,
                "approx_kl": s.approx_kl,
                "clipfrac": s.clipfrac,
                "explained_variance": s.explained_variance,
                "value_loss": s.value_loss,
            }
            if s.update % args.every == 0:
                row.update(_val(validator(trainer.agent, s.update)))
            rows.append(row)
            print(
                f"[{name}] {s.update:3d} val {row.get('perturbed', float('nan')):8.4g} "
                f"nom {row.get('nominal', float('nan')):8.4g} train {row['train_return']:8.4g} "
                f"H {s.entropy:.3f} kl {s.approx_kl:.4f} clip {s.clipfrac:.3f} "
                f"ev {s.explained_variance:.3f} vl {s.value_loss:.4f}",
                flush=True,
            )
        results[name] = {
            "overrides": overrides,
            "label_smoothing": smoothing,
            "sequence": seq_row["perturbed"],
            "warm_fit_iterations": warm["iterations"],
            "rows": rows,
            "best": validator.best,
            "wall_s": time.perf_counter() - wall0,
            "cpu_s": cpu_seconds() - cpu0,
        }
        Path(args.out).write_text(json.dumps(results, indent=1))


def _val(row: dict) -> dict:
    return {k: row[k] for k in ("nominal", "perturbed", "meets_nominal")}


if __name__ == "__main__":
    main()
