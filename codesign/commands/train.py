"""`truss-codesign train DIR --task NAME`: PPO on the GA's design in DIR, resumable.

Reads DIR/channels.json and DIR/sequences.json; checkpoints after every update to
DIR/train_<task>.ckpt (atomic; a rerun resumes from it) with the learning curve beside it in
DIR/train_<task>.json; writes DIR/policy_<task>.pt (the validated choice), the last update's
agent as DIR/train_<task>.last.pt (`evaluate --policy` reads either) and DIR/train_<task>.rrd
(learning curve, validation, and nominal rollouts of the policy and the sequence in 3D).

A task with a GA sequence (`_sequence_run`) and a goal task (`_goal_run`, goto: no sequence
of its own, the goto expert's warm start, validation by goals reached) differ in their env,
warm start, validation and closing rollouts; `_train` drives either the same way.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
import numpy as np

if TYPE_CHECKING:
    from codesign.ppo import PPOConfig

from sim.cli_errors import UserError

NUM_ENVS = 128
"""Envs of the one batched simulator PPO trains in: the compiled kernel steps 128 tables about
a quarter more truss-seconds per CPU second than 32 (`bench/rl_bench.py`, docs/experiments.md)."""
MAX_DEFAULT_PERIOD_S = 1.0  # gaits (forward, turn_left)
MAX_POSE_PERIOD_S = 0.25  # postures (lower, tilt: Task.pose)
ANCHOR_FADE = 1.0
"""Default width of the anchor's pull (`NominalAnchor.pull`): at the training worlds' typical
deviation it is exp(-1) = 0.37, so the pinning lets go where the world departs from the
nominal path (docs/experiments.md compares it with a pull that does not fade)."""
GAIT_EXPERT, POSE_EXPERT = "rollout", "sequence"  # what the warm start imitates by default
RESUME_KEYS = (
    "seed",
    "randomize",
    "reward",
    "control_period_s",
    "dtype",
    "anchored",
    "anchor_fade",
    "expert",
)
"""Settings a resumed run must share with the run it continues."""
SIM_SECONDS_BUDGET = 750_000.0
"""Default training budget in simulated truss-seconds (all envs together): forward 123
updates, turn_left 82, lower and tilt 245; docs/experiments.md gives what it costs in wall and
CPU time."""


CURVE_KEYS = (
    "mean_return",
    "recent_return",
    "entropy",
    "approx_kl",
    "clipfrac",
    "explained_variance",
    "value_loss",
)
"""Per-update figures `train` logs to its recording's `curve/` (returns in the task's units)."""


GOAL_ROLLOUT_STEPS = 40
"""Control steps per env in a goto update's rollout: 120 s at the table's 3 s step, about one
episode (the expert reaches its held-out goals in 110 s on average). Episodes end on their
own and envs start their next at once, so a rollout need not hold whole episodes."""


def default_updates(task_seconds: float, num_envs: int = NUM_ENVS) -> int:
    """Updates that fit the default budget (each update plays two episodes per env)."""
    return max(1, math.ceil(SIM_SECONDS_BUDGET / (2 * num_envs * task_seconds)))


def goal_updates(period: float, num_envs: int = NUM_ENVS) -> int:
    """Updates of a goto run that fit the default budget (`GOAL_ROLLOUT_STEPS` per env each)."""
    return max(1, math.ceil(SIM_SECONDS_BUDGET / (num_envs * GOAL_ROLLOUT_STEPS * period)))


def default_ppo_config(num_updates: int, seed: int, num_steps: int) -> PPOConfig:
    """PPO settings for rollouts of `num_steps` control periods per env (two episodes of a
    sequence task, `GOAL_ROLLOUT_STEPS` of goto) in `NUM_ENVS` envs."""
    from codesign.ppo import PPOConfig

    return PPOConfig(
        seed=seed,
        total_timesteps=num_updates * NUM_ENVS * num_steps,
        learning_rate=3e-4,
        num_envs=NUM_ENVS,
        num_steps=num_steps,
        gamma=0.99,
        gae_lambda=0.95,
        num_minibatches=4,
        update_epochs=4,
        ent_coef=0.0,  # no entropy bonus: the warm start's label smoothing explores
        hidden_size=64,
    )


def _which(row: dict) -> str:
    """Which candidate a validation row is, in words."""
    if row.get("kind") == "sequence":
        return "the GA sequence itself (no update did better)"
    return f"the policy of update {row['update']}"


def default_control_period(step_seconds: float, pose: bool = False) -> float:
    """The sequence step split into whole parts of at most `MAX_DEFAULT_PERIOD_S` (1 s of a
    3 s step), or `MAX_POSE_PERIOD_S` for a posture task. A policy that can act within a GA
    step reacts to a perturbed world, which one acting once per step could not do measurably
    better than the sequence. A posture is corrected in small moves (one 0.25 s switch moves
    a beam 6 mm, a 1 s one 24 mm); a gait learns worse from the 4x longer episodes of
    0.25 s steps (docs/policies.md)."""
    cap = MAX_POSE_PERIOD_S if pose else MAX_DEFAULT_PERIOD_S
    return step_seconds / math.ceil(step_seconds / cap - 1e-9)


@click.command()
@click.argument("design_dir", metavar="DIR", type=click.Path(file_okay=False, exists=True))
@click.option(
    "--task", "task_name", required=True, help="Task name (forward, turn_left, ..., goto)."
)
@click.option("--updates", type=int, default=None, help="PPO updates of the run [budgeted].")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--randomize", is_flag=True, help="Domain randomisation while training (goto: always)."
)
@click.option(
    "--reward",
    type=click.Choice(["shaped", "terminal"]),
    default="shaped",
    show_default=True,
    help="Objective increments every step, or the objective at the end only.",
)
@click.option(
    "--control-period",
    type=float,
    default=None,
    help="Seconds per action; must divide the sequence step [the step / ceil(step / 1 s), "
    "0.25 s for lower and tilt, the step itself for goto].",
)
@click.option("--no-warm-start", is_flag=True, help="Start PPO from scratch, not from the GA.")
@click.option(
    "--no-anchor",
    is_flag=True,
    help="Let PPO change the policy on the nominal path too (default: pinned there to the "
    "warm start, which replays the GA sequence; goto has no nominal path and no anchor).",
)
@click.option(
    "--anchor-fade",
    type=float,
    default=ANCHOR_FADE,
    show_default=True,
    help="Width W of the anchor's pull, exp(-mean(dev^2) / W^2) with dev in units of its "
    "training spread (0 = a pull that does not fade).",
)
@click.option(
    "--expert",
    type=click.Choice(["sequence", "rollout"]),
    default=None,
    help="What the warm start imitates: the GA sequence, or the sequence paused where rollouts "
    f"in each training world say it pays (codesign.expert) [{GAIT_EXPERT} for a gait, "
    f"{POSE_EXPERT} for a posture].",
)
@click.option("--truss", "truss_path", default=None, help="Truss file [found from channels.json].")
@click.option("--fresh", is_flag=True, help="Ignore an existing checkpoint and start over.")
@click.option("--threads", type=int, default=1, show_default=True, help="Torch CPU threads.")
@click.option(
    "--validate-every", type=int, default=3, show_default=True, help="Updates between validations."
)
def train(
    design_dir,
    task_name,
    updates,
    seed,
    randomize,
    reward,
    control_period,
    no_warm_start,
    no_anchor,
    anchor_fade,
    expert,
    truss_path,
    fresh,
    threads,
    validate_every,
) -> None:
    """Train a closed-loop PPO policy for one task on the GA design in DIR."""
    from codesign.design_folder import load_design
    from codesign.tasks import get_task

    folder = Path(design_dir)
    design = load_design(folder, truss_path)
    task = get_task(task_name)
    if anchor_fade is not None and anchor_fade < 0:
        raise UserError(f"--anchor-fade must be >= 0, got {anchor_fade:g}")
    options = {
        "updates": updates,
        "seed": seed,
        "randomize": randomize,
        "reward": reward,
        "control_period": control_period,
        "no_warm_start": no_warm_start,
        "no_anchor": no_anchor,
        "anchor_fade": anchor_fade,
        "expert": expert,
        "threads": threads,
    }
    run = (
        _goal_run(design, task, options)
        if task.takes_goal
        else _sequence_run(design, task, options)
    )
    _train(run, folder, fresh, validate_every)


@dataclass
class _Run:
    """One training run's parts: what `_train` drives, whatever the task."""

    design: Any
    task: Any
    cfg: Any  # EnvConfig
    env: Any
    trainer: Any
    validator: Any
    record: dict
    start: Callable[[], None]  # the warm start (and its validations), run on a fresh start
    finish: Callable[[Any, Path], list[str]]  # closing rollouts of the kept agent: lines, rrd


def _ppo(updates: int, seed: int, num_steps: int, threads: int):
    """`default_ppo_config` for rollouts of `num_steps`, checked, on `threads` torch threads."""
    ppo = dataclasses.replace(default_ppo_config(updates, seed, num_steps), torch_threads=threads)
    try:  # what --updates and --threads make of the PPO settings
        ppo.validate()
    except ValueError as e:
        raise UserError(str(e)) from None
    return ppo


def _record(task, o: dict, cfg, updates: int, anchored: bool, fade, expert) -> dict:
    return {
        "task": task.name,
        "updates": updates,
        "seed": o["seed"],
        "randomize": o["randomize"],
        "reward": o["reward"],
        "control_period_s": cfg.control_period_s,
        "dtype": cfg.dtype,
        "anchored": anchored,
        "anchor_fade": fade if anchored else None,
        "expert": expert,
        "warm_start": None,
        "curve": [],
        "validation": [],
        "seconds": 0.0,
    }


def _sequence_run(design, task, o: dict) -> _Run:
    """A task with a GA sequence: the sequence's env, warm start, anchor and validation."""
    from codesign.design_folder import env_config, rows_per_step
    from codesign.env import TrussVecEnv
    from codesign.policy_eval import run_episodes
    from codesign.policy_net import agent_factory
    from codesign.ppo import Trainer
    from codesign.tasks import show_objective
    from codesign.validation import Validator
    from codesign.warm_start import nominal_anchor, sequence_prior, warm_start

    step = design.sequence(task.name).step_seconds
    period = {"control_period_s": o["control_period"] or default_control_period(step, task.pose)}
    rows_per_step(period["control_period_s"], step)
    cfg = env_config(design, task, o["randomize"], reward=o["reward"], **period)
    seed = o["seed"]
    env = TrussVecEnv(
        design.truss,
        design.channel_map.channels,
        task,
        NUM_ENVS,
        cfg,
        design.channel_map.contraction,
        seed=seed,
    )
    updates = o["updates"] or default_updates(cfg.episode_seconds)
    ppo = _ppo(updates, seed, 2 * env.core.n_steps, o["threads"])
    n_steps, step_s = env.core.n_steps, env.core.period
    anchored = not (o["no_warm_start"] or o["no_anchor"])
    expert = o["expert"] or (POSE_EXPERT if task.pose else GAIT_EXPERT)
    fade = o["anchor_fade"] if o["anchor_fade"] and o["anchor_fade"] > 0 else None
    anchor = nominal_anchor(design, task, cfg, n_steps, step_s, fade) if anchored else None
    trainer = Trainer(env, ppo, agent_factory(anchor))
    plan = None if o["no_warm_start"] else sequence_prior(design, task, n_steps, step_s)
    best_path = design.folder / f"train_{task.name}.best.pt"
    validator = Validator(design, task, cfg.control_period_s, seed, best_path, plan)
    record = _record(task, o, cfg, updates, anchored, fade, None if o["no_warm_start"] else expert)

    def start() -> None:
        if not o["no_warm_start"]:
            record["validation"].append(validator.validate_plan(trainer))
            record["warm_start"] = warm_start(
                trainer, env, design.sequence(task.name), design, task, expert, echo=click.echo
            )
            click.echo(format_warm_start(record["warm_start"], task.units))
        record["validation"].append(validator(trainer.agent, 0, "warm start"))

    def finish(agent, rrd: Path) -> list[str]:
        rollouts = {
            who: run_episodes(
                design,
                task,
                env_config(design, task, False, **extra),
                1,
                seed,
                pol,
                record_every_s=0.1,
            )
            for who, pol, extra in (("policy", agent, period), ("open_loop", None, {}))
        }
        _write_rrd(rrd, design, record["curve"], record["validation"], rollouts)
        m_pol, m_ol = rollouts["policy"][0], rollouts["open_loop"][0]

        def score(value: float) -> str:  # a fall's penalty is no score
            text = show_objective(task.name, float(value), ".4g")
            return text if text == "fell" else f"{text} {task.units}"

        best = validator.best
        return [
            f"kept {_which(best)} (validation: nominal {score(best['nominal'])}, perturbed mean "
            f"{best['perturbed']:.4g} {task.units}); nominal objective: policy "
            f"{score(m_pol['objective'][0])}, open-loop {score(m_ol['objective'][0])}"
        ]

    return _Run(design, task, cfg, env, trainer, validator, record, start, finish)


def _goal_run(design, task, o: dict) -> _Run:
    """A goal-conditioned task (goto): its env of goal episodes, the distilled goto expert
    (`codesign.goto_training`) and validation by goals reached. The worlds are always
    randomised (a goal task has no nominal path to keep), the control period is the
    sequences' step (the expert's), and there is no anchor."""
    from codesign.env import EnvConfig
    from codesign.goto import GotoVecEnv
    from codesign.goto_expert import GotoExpert, expert_period, goto_gaits
    from codesign.goto_training import GotoValidator, format_goto_warm_start, goto_warm_start
    from codesign.policy_net import GoalFeatures, agent_factory
    from codesign.ppo import Trainer
    from sim.observation import observation_layout

    if o["reward"] != "shaped":
        raise UserError(f"--task {task.name}: the reward is shaped (its score as it accrues)")
    if o["expert"] is not None:
        raise UserError(f"--task {task.name}: the warm start distils the goto expert; no --expert")
    gaits = goto_gaits(design)
    for line in gaits.cuts:
        click.echo(f"note: {line}")
    period = expert_period(gaits, o["control_period"])
    cfg = EnvConfig(control_period_s=period, episode_seconds=task.seconds, randomize=True)
    seed = o["seed"]
    env = GotoVecEnv(
        design.truss,
        design.channel_map.channels,
        task,
        NUM_ENVS,
        cfg,
        design.channel_map.contraction,
        seed=seed,
    )
    updates = o["updates"] or goal_updates(period)
    ppo = _ppo(updates, seed, GOAL_ROLLOUT_STEPS, o["threads"])
    fields = {f["name"]: f for f in observation_layout(design.truss, goal=True)["fields"]}
    goal = GoalFeatures(int(fields["goal"]["offset"]))
    trainer = Trainer(env, ppo, agent_factory(goal=goal))
    expert = GotoExpert(design.truss, gaits)
    best_path = design.folder / f"train_{task.name}.best.pt"
    validator = GotoValidator(
        design, task, dataclasses.replace(cfg, randomize=False), seed, best_path
    )
    record = _record(task, o, cfg, updates, False, None, None if o["no_warm_start"] else "goto")
    record["randomize"] = True

    def start() -> None:
        if not o["no_warm_start"]:
            record["warm_start"] = goto_warm_start(
                trainer, env, design, task, expert, echo=click.echo
            )
            click.echo(format_goto_warm_start(record["warm_start"]))
        record["validation"].append(validator(trainer.agent, 0, "warm start"))

    def finish(agent, rrd: Path) -> list[str]:
        _write_rrd(rrd, design, record["curve"], record["validation"], {})
        best = validator.best
        return [
            f"kept {_which(best)} (validation: reached {best['perturbed']:.0%} of "
            f"{len(validator.episodes)} goals, mean time {best['mean_time_s']:.0f} s)"
        ]

    return _Run(design, task, cfg, env, trainer, validator, record, start, finish)


def _train(run: _Run, folder: Path, fresh: bool, validate_every: int) -> None:
    """Resume or start `run`, train it to its updates with a checkpoint after each and a
    validation every `validate_every`, then save the kept and the last agent."""
    from codesign.policy_files import save_policy
    from sim.jsonio import atomic_write_json, read_json

    task, trainer, validator, record = run.task, run.trainer, run.validator, run.record
    updates = record["updates"]
    ckpt = folder / f"train_{task.name}.ckpt"
    side = folder / f"train_{task.name}.json"
    scale = run.env.return_scale
    if ckpt.is_file() and not fresh:
        try:
            trainer.load(ckpt)
        except ValueError as e:
            raise UserError(
                f"{ckpt} does not continue this run ({e}); rerun with its --updates/--seed/"
                "--randomize/--reward, or --fresh to start over"
            ) from None
        saved = read_json(side) if side.is_file() else {}
        for key in RESUME_KEYS:
            if key in saved and saved[key] != record[key]:
                raise UserError(
                    f"{ckpt} was trained with {key}={saved[key]!r}, not {record[key]!r}; "
                    "rerun with the same options, or --fresh to start over"
                )
        record.update(saved)
        record["curve"] = record["curve"][: trainer.update]
        record["validation"] = [v for v in record["validation"] if v["update"] <= trainer.update]
        validator.restore()
        click.echo(f"resuming {ckpt} at update {trainer.update}/{updates}")
    else:
        t0 = time.perf_counter()
        run.start()
        record["seconds"] += time.perf_counter() - t0

    def show(stats) -> str:
        if stats is None:
            return ""
        best = validator.best
        return (
            f"return {stats.recent_return * scale:.4g} {task.units}, best validated "
            f"{best['perturbed']:.4g} ({_which(best)})"
        )

    remaining = updates - trainer.update
    with click.progressbar(
        length=remaining, label=f"train {task.name}", item_show_func=show, show_pos=True
    ) as bar:
        for _ in range(remaining):
            t0 = time.perf_counter()
            stats = trainer.train(1)[0]
            trainer.save(ckpt)
            if stats.update % validate_every == 0 or stats.update == updates:
                record["validation"].append(validator(trainer.agent, stats.update))
            record["seconds"] += time.perf_counter() - t0
            record["curve"].append(
                {
                    "update": stats.update,
                    "global_step": stats.global_step,
                    "mean_return": stats.mean_return * scale,
                    "recent_return": stats.recent_return * scale,
                    "entropy": stats.entropy,
                    "approx_kl": stats.approx_kl,
                    "clipfrac": stats.clipfrac,
                    "explained_variance": stats.explained_variance,
                    "value_loss": stats.value_loss,
                    "sps": stats.sps,
                }
            )
            atomic_write_json(side, record)
            bar.update(1, stats)
            if not sys.stdout.isatty():  # the bar draws only on a terminal: log a line
                click.echo(
                    f"update {stats.update}/{updates}  {show(stats)}  {record['seconds']:.0f} s"
                )

    best = validator.best
    agent = validator.best_agent(trainer)
    policy_path = folder / f"policy_{task.name}.pt"
    extra = {"train_seconds": record["seconds"], "chosen": best}
    save_policy(policy_path, agent, trainer, run.design, task, run.cfg, extra)
    last = record["validation"][-1] if record["validation"] else None
    extra = {"train_seconds": record["seconds"], "chosen": last}
    save_policy(
        folder / f"train_{task.name}.last.pt",
        trainer.agent,
        trainer,
        run.design,
        task,
        run.cfg,
        extra,
    )
    rrd = folder / f"train_{task.name}.rrd"
    lines = run.finish(agent, rrd)
    click.echo(
        f"trained {task.name} for {trainer.update} updates ({trainer.global_step} env steps) in "
        f"{record['seconds']:.0f} s; " + "; ".join(lines)
    )
    for path in (policy_path, rrd):
        click.echo(f"wrote {path}")


def _write_rrd(
    path: Path, design, curve: list[dict], validation: list[dict], rollouts: dict
) -> None:
    """Learning curve on the `update` timeline, evaluation rollouts in 3D on `sim_time`."""
    import rerun as rr

    from sim.rerun_truss import log_ground, log_trajectory, open_recording

    rec = open_recording("truss-train", path)
    for row in curve:
        rec.set_time("update", sequence=int(row["update"]))
        for key in CURVE_KEYS:
            if key in row and np.isfinite(row[key]):
                rec.log(f"curve/{key}", rr.Scalars(float(row[key])))
    sequence = next((r for r in validation if r.get("kind") == "sequence"), None)
    for row in validation:
        rec.set_time("update", sequence=int(row["update"]))
        for key in ("nominal", "perturbed", "mean_time_s"):
            if key in row and np.isfinite(row[key]):
                rec.log(f"validation/{key}", rr.Scalars(float(row[key])))
        if sequence is not None:  # the level a policy must beat, on the same timeline
            rec.log("validation/sequence_perturbed", rr.Scalars(float(sequence["perturbed"])))
    log_ground(rec)
    for who, (_, core) in rollouts.items():
        log_trajectory(
            rec,
            design.truss,
            core.fine_trajectory(),
            design.channel_map.channels,
            entity=f"eval/{who}",
        )
    rec.flush()


def format_warm_start(w: dict, units: str) -> str:
    """One line of what the warm start did (its record in train_<task>.json)."""
    parts = [
        f"warm start ({w['expert']} expert): imitates it on {w['accuracy']:.0%} of "
        f"{w['transitions']} transitions ({w['nominal_accuracy']:.0%} from the nominal "
        f"start) after {w['iterations']} fit steps"
    ]
    ex = w.get("rollout_expert")
    if ex:
        parts.append(
            f"the expert scores {ex['objective']:.4g} {units} against the sequence's "
            f"{ex['sequence_objective']:.4g} in {ex['worlds']} worlds "
            f"({ex['deviations']} deviations)"
        )
    return "; ".join(parts)
