"""`truss-codesign evaluate DIR --task NAME`: the GA's open-loop sequence against the trained
policy, from the nominal start and over 50 perturbed starts and worlds, as one table."""

from __future__ import annotations

from pathlib import Path

import click

from codesign.worlds import EVAL_SEED, EVAL_WORLDS


@click.command()
@click.argument("design_dir", metavar="DIR", type=click.Path(file_okay=False, exists=True))
@click.option("--task", "task_name", required=True, help="Task name (forward, turn_left, ...).")
@click.option(
    "--episodes", type=int, default=EVAL_WORLDS, show_default=True, help="Perturbed episodes."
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
    design.sequence(task.name)
    path = Path(policy_path) if policy_path else folder / f"policy_{task.name}.pt"
    agent, meta = load_policy_file(path, design, task.name)
    results = evaluation(design, task, agent, meta["control_period_s"], episodes, seed)
    click.echo(format_table(task, results, episodes))
