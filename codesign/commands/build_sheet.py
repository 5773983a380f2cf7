"""`truss-codesign build-sheet DIR --out OUT`: the build sheet of a design (joints and their
ports, air paths, valve wiring, parts) as one HTML page and four CSV files."""

from __future__ import annotations

import click
import numpy as np

from sim.cli_errors import UserError


def parse_board(text: str | None) -> np.ndarray | None:
    """'X,Y,Z' in metres -> (3,) array; None stays None (the body's centre)."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        xyz = np.array([float(p) for p in parts])
    except ValueError:
        xyz = np.zeros(0)
    if xyz.shape != (3,) or not np.isfinite(xyz).all():
        raise UserError(f"--board: expected X,Y,Z in metres (three numbers), got {text!r}")
    return xyz


@click.command("build-sheet")
@click.argument("design_dir", metavar="DIR", type=click.Path(file_okay=False, exists=True))
@click.option(
    "--out",
    "out",
    required=True,
    type=click.Path(file_okay=False),
    help="Folder for build_sheet.html, beams.csv, joints.csv, wiring.csv, parts.csv.",
)
@click.option("--truss", "truss_path", default=None, help="Truss file [found from channels.json].")
@click.option(
    "--board",
    "board",
    default=None,
    metavar="X,Y,Z",
    help="Valve board position in metres, for the tube lengths [the body's centre].",
)
def build_sheet_cmd(design_dir, out, truss_path, board) -> None:
    """Write the build sheet of DIR's channel map: joints with their ports in order, the air
    paths inside each joint, valve wiring and tubes, parts list."""
    from codesign.build_sheet_files import write_build_sheet

    sheet, paths = write_build_sheet(design_dir, out, truss_path, parse_board(board))
    tube = next(p for p in sheet.parts if p.part == "tube")
    valves = next(p for p in sheet.parts if p.part == "valve")
    click.echo(
        f"build sheet of {sheet.truss.name}: {sheet.truss.n_nodes} joints, "
        f"{sheet.truss.n_beams} beams, {valves.quantity} valves, "
        f"{tube.quantity / 1000:.2f} m of tube"
    )
    for p in paths:
        click.echo(f"wrote {p}")
