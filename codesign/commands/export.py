"""`truss-codesign export DIR --task NAME --out NAME.onnx` (or `--all`): trained policies as
self-contained `truss-policy/1` ONNX files, plus the open-loop sequences, channel map and
truss.json beside them, so the folder is a design the host plays back and finds the truss of."""

from __future__ import annotations

from pathlib import Path

import click

from sim.cli_errors import UserError


@click.command("export")
@click.argument("design_dir", metavar="DIR", type=click.Path(file_okay=False, exists=True))
@click.option("--task", "task_name", default=None, help="Task whose policy to export.")
@click.option("--out", "out", default=None, help="Output .onnx (one task) or folder (--all).")
@click.option("--all", "all_tasks", is_flag=True, help="Every task with a DIR/policy_<task>.pt.")
@click.option("--truss", "truss_path", default=None, help="Truss file [found from channels.json].")
def export_cmd(design_dir, task_name, out, all_tasks, truss_path) -> None:
    """Export trained policies of DIR to ONNX; copy channels.json, sequences.json and the truss
    (truss.json) along."""
    from codesign.design_folder import load_design
    from codesign.policy_files import load_policy_file
    from codesign.tasks import get_task
    from export.design_files import DESIGN_TRUSS, save_design_truss
    from export.onnx_export import export_policy
    from export.policy import load_policy
    from sim.jsonio import atomic_write_bytes
    from sim.truss import load_truss

    folder = Path(design_dir)
    if all_tasks == (task_name is not None):
        raise UserError("give either --task NAME or --all")
    design = load_design(folder, truss_path)
    if all_tasks:
        tasks = sorted(p.stem[len("policy_") :] for p in folder.glob("policy_*.pt"))
        if not tasks:
            raise UserError(f"{folder}: no policy_<task>.pt to export (train first)")
        out_dir = Path(out) if out else folder
        targets = {t: out_dir / f"{t}.onnx" for t in tasks}
    else:
        target = Path(out) if out else folder / f"{task_name}.onnx"
        targets = {task_name: target}
    for task, path in targets.items():
        agent, meta = load_policy_file(folder / f"policy_{task}.pt", design, task)
        path.parent.mkdir(parents=True, exist_ok=True)
        export_policy(
            agent.actor_with_norm,
            path,
            design.truss,
            design.channel_doc,
            task,
            meta["control_period_s"],
            meta["episode_seconds"],
            goal=get_task(task).takes_goal,
        )
        policy = load_policy(path)
        takes = ", takes a goal" if policy.goal else ""
        click.echo(
            f"wrote {path} ({policy.n_channels} channels, obs {policy.observation_size}, "
            f"period {policy.control_period:g} s{takes})"
        )
    for dest_dir in sorted({p.parent.resolve() for p in targets.values()}):
        if dest_dir != folder.resolve():
            for name in ("channels.json", "sequences.json"):
                atomic_write_bytes(dest_dir / name, (folder / name).read_bytes())
                click.echo(f"wrote {dest_dir / name} (open-loop playback)")
        beside = dest_dir / DESIGN_TRUSS
        if not (beside.is_file() and load_truss(beside).hash == design.truss.hash):
            save_design_truss(dest_dir, design.truss)
            click.echo(f"wrote {beside} (the truss, for the design files beside it)")
