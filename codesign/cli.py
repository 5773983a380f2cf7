"""`truss-codesign`: check, simulate, evolve, train, evaluate and export trusses, and write
the build sheet of a design.

Each command lives in its own module under `codesign/commands/`; this file only groups them,
and `sim.cli_errors.run_cli` turns our errors into one line and a non-zero exit code.
"""

from __future__ import annotations

import click

from codesign.commands import build_sheet, check, evaluate, evolve, export, simulate, train
from sim.cli_errors import run_cli


@click.group()
def cli() -> None:
    """Co-design pneumatic variable-geometry trusses: channels, valve sequences and policies."""


cli.add_command(check.check)
cli.add_command(simulate.simulate)
cli.add_command(evolve.evolve)
cli.add_command(train.train)
cli.add_command(evaluate.evaluate)
cli.add_command(export.export_cmd)
cli.add_command(build_sheet.build_sheet_cmd)


def main() -> None:
    """Entry point of `truss-codesign`."""
    run_cli(cli)


if __name__ == "__main__":
    main()
