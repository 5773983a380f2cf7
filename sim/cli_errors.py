"""How both command lines (`truss-codesign`, `truss-host`) end on an error: `run_cli` prints
click's errors, the project's (`sim.errors.TrussError`) and the system's (`OSError`) as one line
`error: ...` with exit code 1, and lets anything else, a bug, up with its traceback.

It lives in `sim`, which every package may import: the host imports neither the co-design
package nor torch.
"""

from __future__ import annotations

import sys

import click

from sim.errors import TrussError


class UserError(TrussError, click.ClickException):
    """A command's refusal of its command line or of what it was asked to do; one line."""


def run_cli(group: click.Group, aborted: str = "aborted") -> None:
    """Run a click group: a usage error as click shows it (exit 2), Ctrl-C as `aborted` (exit
    130), click's errors, our errors (`TrussError`) and the system's (`OSError`: a missing file,
    a permission, a serial port) as one line `error: ...` with exit code 1. Anything else is a
    bug and goes up with its traceback."""
    try:
        group.main(standalone_mode=False)
    except click.exceptions.Abort:
        click.echo(aborted, err=True)
        sys.exit(130)
    except click.UsageError as e:
        e.show()
        sys.exit(e.exit_code)
    except click.ClickException as e:
        click.echo(f"error: {e.format_message()}", err=True)
        sys.exit(1)
    except (TrussError, OSError) as e:
        click.echo(f"error: {e}", err=True)
        sys.exit(1)
