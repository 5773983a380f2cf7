"""`truss-host`: run policies and sequences on the valve board or the SIL emulator.

Commands: `sil` (the emulator), `run` (closed loop with an ONNX policy), `play` (open-loop
sequence), `info`, `valves`, `monitor`. Errors print as one line `error: ...`, exit code 1.
Imports only sim, export's loaders, numpy, pyserial, onnxruntime, rerun and click.
"""

from __future__ import annotations

import sys

import click

from host.device import DeviceError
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
    except (DeviceError, FileFormatError, ValueError, OSError, RuntimeError) as e:
        click.echo(f"error: {e}", err=True)
        sys.exit(1)


def parse_mask(text: str) -> int:
    """`0x05`, `5` or `0b101` -> 5; refuses anything outside 0..0xFF."""
    try:
        mask = int(text, 0)
    except ValueError:
        raise UserError(f"valve mask {text!r} is not a number (try 0x05 or 0b101)") from None
    if not 0 <= mask <= 0xFF:
        raise UserError(f"valve mask {text} is outside 0..0xFF")
    return mask


@click.group()
def cli() -> None:
    """Drive a pneumatic truss: valve board, SIL emulator, policies and sequences."""


@cli.command()
@click.option("--truss", "truss_path", required=True, type=click.Path(dir_okay=False))
@click.option(
    "--channels",
    "channels_path",
    type=click.Path(dir_okay=False),
    help="channels.json of the plant (default: the policy's, else round-robin)",
)
@click.option(
    "--policy",
    "policy_path",
    type=click.Path(dir_okay=False),
    help="take the plant's channel map from this policy",
)
@click.option("--speed", default=1.0, show_default=True, help="plant speed x real time")
@click.option("--link", "link_path", help="Unix socket reporting the plant's true state")
@click.option("--firmware", help="run this firmware ELF in the simavr harness as the device")
@click.option("--harness", help="simavr harness binary (default build/firmware/truss-fw-sim)")
@click.option("--board-channels", default=8, show_default=True, help="channels HELLO reports")
@click.option("--drop", default=0.0, help="rate of bytes lost (both directions)")
@click.option("--corrupt", default=0.0, help="rate of bytes with one bit flipped")
@click.option("--delay", default=0.0, help="rate of bytes that stall the stream")
@click.option("--delay-ms", default=20.0, show_default=True, help="length of one stall")
@click.option("--silent-after", type=float, help="stop sending after this many seconds")
@click.option("--silent-for", type=float, help="... for this long (default: for good)")
@click.option("--reset-after", type=float, help="reset the device once after this many seconds")
@click.option("--seed", default=0, show_default=True, help="seed of the fault injection")
def sil(
    truss_path: str,
    channels_path: str | None,
    policy_path: str | None,
    speed: float,
    link_path: str | None,
    firmware: str | None,
    harness: str | None,
    board_channels: int,
    drop: float,
    corrupt: float,
    delay: float,
    delay_ms: float,
    silent_after: float | None,
    silent_for: float | None,
    reset_after: float | None,
    seed: int,
) -> None:
    """SIL emulator: prints its pty path, then PINS/RESET/RXEND report lines."""
    from host.designs import plant_channels
    from host.plant import Plant
    from host.sil import Emulator, Faults
    from sim.truss import load_truss

    for name, rate in (("drop", drop), ("corrupt", corrupt), ("delay", delay)):
        if not 0.0 <= rate <= 1.0:
            raise UserError(f"--{name} {rate} is not a rate in 0..1")
    if not 1 <= board_channels <= 8:
        raise UserError(f"--board-channels {board_channels} is outside 1..8")
    truss = load_truss(truss_path)
    channels = plant_channels(truss, channels_path, policy_path)
    faults = Faults(drop, corrupt, delay, delay_ms, silent_after, silent_for, reset_after, seed)
    emu = Emulator(
        Plant(truss, channels),
        speed=speed,
        faults=faults,
        link_path=link_path,
        board_channels=board_channels,
        firmware=firmware,
        harness=harness,
    )
    emu.run()
    rtf = emu.realtime_factor()
    click.echo(
        f"sil: plant ran {emu.plant.sim.time:.2f} s simulated, real-time factor {rtf:.1f}",
        err=True,
    )


def main() -> None:
    """Entry point of `truss-host`."""
    run_cli(cli)


if __name__ == "__main__":
    main()
