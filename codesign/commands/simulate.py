"""`truss-codesign simulate`: play a valve pattern on a truss, save the trajectory and a recording."""

from __future__ import annotations

import click
import numpy as np

from sim.engine import Simulator, rollout, settled_start
from sim.jsonio import atomic_write_bytes
from sim.truss import Truss, load_truss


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
@click.option("--seconds", type=float, default=12.0, show_default=True, help="Simulated duration.")
@click.option(
    "--channels",
    "channels_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Channel map (channels.json); default: every active beam in channel 0.",
)
@click.option(
    "--sample-seconds", type=float, default=0.1, show_default=True, help="Recording interval."
)
@click.option(
    "--out", type=click.Path(dir_okay=False), default=None, help="Write times/positions to .npz."
)
@click.option(
    "--rrd", type=click.Path(dir_okay=False), default=None, help="Write a rerun recording."
)
def simulate(
    truss_path, pattern, step_seconds, seconds, channels_path, sample_seconds, out, rrd
) -> None:
    """Simulate TRUSS standing on the ground while a valve pattern plays."""
    truss = load_truss(truss_path)
    if channels_path:
        from export.design_files import load_channels

        channels = np.asarray(load_channels(channels_path, truss).channels)
    else:
        channels = default_channels(truss)
    pat = parse_pattern(pattern, truss.n_channels)
    sim = Simulator(truss, channels[None])
    sim.reset(settled_start(truss))
    traj = rollout(sim, pat[None], seconds, step_seconds, record_every_s=sample_seconds)
    pos = traj.positions[:, 0]
    if out:
        save_npz(out, times=traj.times, positions=pos)
    if rrd:
        from sim.rrlog import log_ground, log_trajectory, open_recording

        rec = open_recording("truss-simulate", rrd)
        log_ground(rec)
        log_trajectory(rec, truss, traj, channels)
        rec.flush()
    c0, c1 = pos[0].mean(axis=0), pos[-1].mean(axis=0)
    click.echo(f"simulated {traj.times[-1]:.1f} s of {truss.name} ({sim.dt * 1e3:g} ms steps): "
               f"centroid moved {np.linalg.norm((c1 - c0)[:2]):.3f} m, "
               f"height {c0[2]:.3f} -> {c1[2]:.3f} m")  # fmt: skip
    for path in (out, rrd):
        if path:
            click.echo(f"wrote {path}")
