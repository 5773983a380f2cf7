"""`truss-codesign evaluate DIR --task NAME`: the GA's open-loop sequence against the trained
policy, from the nominal start and over 50 perturbed starts and worlds, as one table. For a
goal task (goto): the goto expert against the policy over 100 held-out worlds with goals,
success and mean time to reach by distance band (`codesign.goto_training.goto_evaluation`)."""

from __future__ import annotations

from pathlib import Path

import click

from codesign.worlds import EVAL_SEED, EVAL_WORLDS, GOAL_EVAL_WORLDS
from sim.cli_errors import UserError


@click.command()
@click.argument("design_dir", metavar="DIR", type=click.Path(file_okay=False, exists=True))
@click.option("--task", "task_name", required=True, help="Task name (forward, turn_left, ...).")
@click.option(
    "--episodes",
    type=int,
    default=None,
    help=f"Perturbed episodes [{EVAL_WORLDS}; goto: {GOAL_EVAL_WORLDS}, each with a goal].",
)
@click.option("--seed", type=int, default=EVAL_SEED, show_default=True, help="Seed of the worlds.")
@click.option("--truss", "truss_path", default=None, help="Truss file [found from channels.json].")
@click.option("--policy", "policy_path", default=None, help="Policy file [DIR/policy_<task>.pt].")
def evaluate(design_dir, task_name, episodes, seed, truss_path, policy_path) -> None:
    """Print task measures (physical units) of open-loop sequence and policy, mean +- std."""
    from codesign.design_folder import load_design
    from codesign.policy_eval import evaluation, format_table
    from codesign.policy_files import load_policy_file
    from codesign.tasks import get_task

    folder = Path(design_dir)
    design = load_design(folder, truss_path)
    task = get_task(task_name)
    if episodes is not None and episodes < 1:
        raise UserError(f"--episodes must be at least 1, got {episodes}")
    if not task.takes_goal:
        design.sequence(task.name)
    path = Path(policy_path) if policy_path else folder / f"policy_{task.name}.pt"
    agent, meta = load_policy_file(path, design, task.name)
    if task.takes_goal:
        click.echo(_goal_table(design, task, agent, meta, episodes or GOAL_EVAL_WORLDS, seed))
        return
    episodes = episodes or EVAL_WORLDS
    results = evaluation(design, task, agent, meta["control_period_s"], episodes, seed)
    click.echo(format_table(task, results, episodes))


def _goal_table(design, task, agent, meta: dict, episodes: int, seed: int) -> str:
    """The goto expert and the policy over `episodes` held-out worlds with goals."""
    from codesign.env import EnvConfig
    from codesign.goto import format_band_table
    from codesign.goto_expert import GotoExpert, goto_gaits
    from codesign.goto_training import goto_evaluation
    from codesign.tasks import GOAL_RADIUS_M

    cfg = EnvConfig(
        control_period_s=meta["control_period_s"],
        episode_seconds=meta["episode_seconds"],
    )
    expert = GotoExpert(design.truss, goto_gaits(design))
    results = goto_evaluation(design, task, agent, expert, cfg, episodes, seed)
    where = (
        f"{episodes} held-out worlds (seed {seed}: random yaw and offset, friction +-30 %, "
        f"actuator speed +-20 %), goals uniform within {GOAL_RADIUS_M:g} m; mean time over the "
        "goals reached"
    )
    return format_band_table(task, results, where)
