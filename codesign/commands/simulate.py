"""`truss-codesign simulate`: play a valve pattern on a truss, save the trajectory and a recording."""

from __future__ import annotations

import click
import numpy as np

from codesign.checks import settle_test
from codesign.rollouts import RECORD_EVERY_S, start_pose
from sim.engine import Simulator, rollout, settled_start
from sim.jsonio import atomic_write_bytes
from sim.motion import motion
from sim.truss import Truss, load_truss

SECONDS = 12.0  # simulated without --seconds and without a task
SAMPLE_SECONDS = 0.1  # recording interval without --sample-seconds and without a task


def parse_pattern(text: str, n_channels: int) -> np.ndarray:
    """'1,0,3' -> (steps, C) bool; each item is a channel bitmask (bit i = channel i)."""
    rows = []
    for n, item in enumerate(text.split(",")):
        item = item.strip()
        try:
            mask = int(item, 0)
        except ValueError:
            raise click.BadParameter(
                f"item {n} ({item!r}) is not an integer bitmask", param_hint="--valves"
            ) from None
        if not 0 <= mask < (1 << n_channels):
            raise click.BadParameter(
                f"item {n} ({mask}) is out of range 0..{(1 << n_channels) - 1} for {n_channels} channels",
                param_hint="--valves",
            )
        rows.append([(mask >> c) & 1 for c in range(n_channels)])
    return np.array(rows, dtype=bool)


def save_npz(path: str, **arrays: np.ndarray) -> None:
    """Write an .npz file atomically."""
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def default_channels(truss: Truss) -> np.ndarray:
    """Every active beam in channel 0."""
    return np.where(truss.passive, -1, 0)


@click.command()
@click.argument("truss_path", metavar="TRUSS", type=click.Path(dir_okay=False))
@click.option(
    "--valves",
    "pattern",
    default="1,0",
    show_default=True,
    help="Comma-separated channel bitmasks, one per step, repeated.",
)
@click.option(
    "--step-seconds", type=float, default=None, help="Seconds per pattern step [truss default]."
)
@click.option(
    "--seconds",
    type=float,
    default=None,
    help=f"Simulated duration [{SECONDS:g} s, or the task's].",
)
@click.option(
    "--channels",
    "channels_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Channel map (channels.json); default: every active beam in channel 0.",
)
@click.option(
    "--sequences",
    "sequences_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Per-task valve sequences (sequences.json, needs --channels and --task).",
)
@click.option("--task", default=None, help="Task whose sequence to play; prints its measures.")
@click.option(
    "--sample-seconds",
    type=float,
    default=None,
    help=f"Recording interval [{SAMPLE_SECONDS:g} s; with --task {RECORD_EVERY_S:g} s, the frames "
    "the GA measures tasks on].",
)
@click.option(
    "--out", type=click.Path(dir_okay=False), default=None, help="Write times/positions to .npz."
)
@click.option(
    "--rrd", type=click.Path(dir_okay=False), default=None, help="Write a rerun recording."
)
def simulate(
    truss_path,
    pattern,
    step_seconds,
    seconds,
    channels_path,
    sequences_path,
    task,
    sample_seconds,
    out,
    rrd,
) -> None:
    """Simulate TRUSS standing on the ground while a valve pattern plays (or a designed
    task's sequence, with --channels MAP --sequences SEQ --task NAME)."""
    truss = load_truss(truss_path)
    contraction = None
    if (sequences_path is None) != (task is None) or (sequences_path and not channels_path):
        raise click.UsageError("--sequences and --task go together, with --channels")
    if channels_path:
        from export.design_files import load_channels

        cmap = load_channels(channels_path, truss)
        channels = np.asarray(cmap.channels)
        contraction = None if cmap.contraction is None else np.asarray(cmap.contraction)[None]
    else:
        channels = default_channels(truss)
    if sequences_path:
        from codesign.tasks import get_task, show_objective
        from export.design_files import load_sequences

        seqs = load_sequences(sequences_path, truss, cmap)
        if task not in seqs:
            raise click.BadParameter(
                f"{sequences_path} has no sequence for {task!r} (has: {', '.join(seqs)})",
                param_hint="--task",
            )
        pat = np.asarray(seqs[task].pattern)
        step_seconds = step_seconds or seqs[task].step_seconds
        seconds = seconds or seqs[task].seconds
        get_task(task)
    else:
        pat = parse_pattern(pattern, truss.n_channels)
    seconds = seconds or SECONDS
    if sample_seconds is None:
        sample_seconds = RECORD_EVERY_S if task else SAMPLE_SECONDS
    sim = Simulator(truss, channels[None], contraction=contraction)
    if contraction is None:
        sim.reset(settled_start(truss))
    else:
        sim.reset(start_pose(truss, sim, contraction))
    traj = rollout(sim, pat[None], seconds, step_seconds, record_every_s=sample_seconds)
    pos = traj.positions[:, 0]
    if out:
        save_npz(out, times=traj.times, positions=pos)
    if rrd:
        from sim.rerun_truss import log_ground, log_trajectory, open_recording

        rec = open_recording("truss-simulate", rrd)
        log_ground(rec)
        log_trajectory(rec, truss, traj, channels)
        rec.flush()
    c0, c1 = pos[0].mean(axis=0), pos[-1].mean(axis=0)
    mv = motion(truss, pos)  # the body's travel and heading, as the tasks and the host read them
    click.echo(
        f"simulated {traj.times[-1]:.1f} s of {truss.name} ({sim.dt * 1e3:g} ms steps): "
        f"moved {mv['forward_m']:+.3f} m forward, {mv['left_m']:+.3f} m left, turned "
        f"{mv['heading_deg']:+.1f} deg, height {c0[2]:.3f} -> {c1[2]:.3f} m"
    )
    collapse = settle_test(truss).problem()
    if collapse:  # the run starts from the settled pose: say when that pose is a collapse
        click.echo(f"warning: {truss_path}: settle: {collapse}", err=True)
    if task:
        from codesign.search import format_measures

        t = get_task(task)
        m = {k: float(v[0]) for k, v in t.measure(truss, traj).items()}
        m["objective"] = float(t.objective(truss, traj)[0])
        obj = show_objective(task, m["objective"], ".4g")
        units = "" if obj == "fell" else f" {t.units}"
        click.echo(f"task {task} ({t.description}): objective {obj}{units}")
        click.echo("  " + format_measures(task, m))
    for path in (out, rrd):
        if path:
            click.echo(f"wrote {path}")
