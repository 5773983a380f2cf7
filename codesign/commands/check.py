"""`truss-codesign check TRUSS`: validate a truss file and summarise it."""

from __future__ import annotations

import click

from sim.engine import Simulator
from sim.truss import load_truss


@click.command()
@click.argument("truss_path", metavar="TRUSS", type=click.Path(dir_okay=False))
def check(truss_path: str) -> None:
    """Validate TRUSS (format, mirror symmetry, channel layout, legs, settling, rigidity) and
    print nodes, beams, groups, channels, the settle test and the simulator's time step. Each
    problem is one `error: TRUSS: part: ...` line (exit 1); warnings do not fail."""
    from codesign.checks import check_truss

    t = load_truss(truss_path)
    rep = check_truss(t)
    sim = Simulator(t, [[0] * t.n_beams])
    span = t.nodes.max(axis=0) - t.nodes.min(axis=0)
    verdict = "valid" if not rep.errors else f"{len(rep.errors)} problem(s) in"
    click.echo(
        f"{t.name}: {verdict} {t.n_nodes} nodes, {t.n_beams} beams "
        f"({int(t.passive.sum())} passive), {t.n_channels} channels"
    )
    click.echo(
        f"  size      {span[0]:.3f} x {span[1]:.3f} x {span[2]:.3f} m, "
        f"mass {sim.masses.sum():.2f} kg, hash {t.hash}"
    )
    lengths = t.build_lengths
    click.echo(
        f"  beams     {lengths.min():.3f}..{lengths.max():.3f} m built, "
        f"extend to {t.actuator.extended_length_m} m at {t.actuator.speed_m_per_s} m/s"
    )
    for g, members in t.groups.items():
        click.echo(f"  group     {g}: {len(members)} nodes")
    pairs = ", ".join(f"{a}<->{b}" for a, b in t.mirror_pairs) or "none"
    selfm = ", ".join(str(c) for c in t.self_mirrored) or "none"
    click.echo(f"  channels  mirror pairs {pairs}; self-mirrored {selfm}")
    sym = "none" if t.symmetry is None else f"plane normal {list(t.symmetry.plane_normal)}"
    click.echo(f"  symmetry  {sym}")
    if rep.layout:
        click.echo(f"  layout    {rep.layout}")
    assert rep.settle is not None and rep.rigidity is not None
    click.echo(f"  settle    {rep.settle.summary()}")
    click.echo(f"  rigidity  {rep.rigidity.summary()}")
    click.echo(
        f"  physics   time step {sim.dt * 1e3:g} ms (stability bound "
        f"{sim.stability_bound * 1e3:.3f} ms)"
    )
    for w in rep.warnings:
        click.echo(f"warning: {truss_path}: {w}", err=True)
    for e in rep.errors:
        click.echo(f"error: {truss_path}: {e}", err=True)
    if rep.errors:
        raise SystemExit(1)
