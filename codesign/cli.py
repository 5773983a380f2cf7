"""`truss-codesign`: check, simulate, evolve, train, evaluate and export trusses, and write
the build sheet of a design.

Each command lives in its own module under `codesign/commands/`; this file only groups them
and turns our errors into one line and a non-zero exit code.
"""

from __future__ import annotations

import sys

import click

from sim.jsonio import FileFormatError


class UserError(click.ClickException):
    """An error the user can act on; printed as one line."""


def run_cli(group: click.Group) -> None:
    """Run a click group, printing known errors as `error: ...` with exit code 1."""
    try:
        group.main(standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(130)
    except click.UsageError as e:
        e.show()
        sys.exit(e.exit_code)
    except click.ClickException as e:
        click.echo(f"error: {e.format_message()}", err=True)
        sys.exit(1)
    except (FileFormatError, ValueError, OSError) as e:
        click.echo(f"error: {e}", err=True)
        sys.exit(1)


@click.group()
def cli() -> None:
    """Co-design pneumatic variable-geometry trusses: channels, valve sequences and policies."""


def _register() -> None:
    from codesign.commands import build_sheet, check, evaluate, evolve, export, simulate, train

    cli.add_command(check.check)
    cli.add_command(simulate.simulate)
    cli.add_command(evolve.evolve)
    cli.add_command(train.train)
    cli.add_command(evaluate.evaluate)
    cli.add_command(export.export_cmd)
    cli.add_command(build_sheet.build_sheet_cmd)


def main() -> None:
    _register()
    run_cli(cli)


if __name__ == "__main__":
    main()
