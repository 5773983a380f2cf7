"""Both command lines end on an error the same way (`sim.cli_errors.run_cli`): the project's
errors (`sim.errors.TrussError`), click's and the system's (`OSError`) as one line
`error: ...` with exit code 1; anything else is a bug and comes out with its traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import click
import pytest

import codesign.cli
import host.cli
from codesign.build_sheet import BuildSheetError
from codesign.cluster import ClusterError, ClusterLost, WorkerMismatch
from codesign.gene import GrowthError
from export.policy import PolicyFormatError
from host.designs import PlantMismatchError
from host.device import CommandRejected, DeviceError, HandshakeError, NoReplyError
from host.link import DeviceFaulted, LinkLost, Terminated
from host.protocol import ProtocolError
from host.sil import EmulatorError
from host.twin import PlantLinkError
from sim.cli_errors import UserError
from sim.engine import SimulationError
from sim.errors import SettingError, TrussError
from sim.jsonio import FileFormatError
from sim.mirror import SymmetryError
from sim.observation import ObservationError
from sim.truss import TrussFormatError

ROOT = Path(__file__).resolve().parent.parent
CLIS = {"truss-codesign": codesign.cli, "truss-host": host.cli}
ERRORS = {  # what the user gets wrong: one line each
    "file": FileFormatError("design/channels.json: beam 3: channel 9 is out of range 0..5"),
    "setting": SettingError("--pick best:fly: task 'fly' is not one of forward, lower"),
    "user": UserError("give either --task NAME or --all"),
    "device": NoReplyError("/dev/ttyACM0: no reply to Status (seq 4) after 20 tries"),
    "system": FileNotFoundError(2, "No such file or directory", "truss.json"),
    "cluster": ClusterLost("lost the Dask scheduler tcp://127.0.0.1:8786 mid-evaluation"),
}
BUGS = {  # what the code gets wrong: a traceback each
    "value": ValueError("operands could not be broadcast together with shapes (3,) (4,)"),
    "key": KeyError("channels"),
    "runtime": RuntimeError("dictionary changed size during iteration"),
    "type": TypeError("unsupported operand type(s) for +: 'int' and 'str'"),
}


@pytest.fixture(params=sorted(CLIS))
def cli(request):
    """A CLI module with one more command, `boom KIND`, that raises ERRORS or BUGS[KIND]."""
    module = CLIS[request.param]

    @click.command("boom")
    @click.argument("kind")
    def boom(kind: str) -> None:
        raise {**ERRORS, **BUGS}[kind]

    module.cli.add_command(boom)
    yield module
    module.cli.commands.pop("boom")


def main(module, monkeypatch, *argv: str) -> int:
    """Run the CLI's entry point on argv; its exit code."""
    monkeypatch.setattr(sys, "argv", [module.__name__, *argv])
    with pytest.raises(SystemExit) as e:
        module.main()
    return e.value.code


@pytest.mark.parametrize("kind", sorted(ERRORS))
def test_our_errors_are_one_line_and_exit_code_1(cli, monkeypatch, capsys, kind) -> None:
    assert main(cli, monkeypatch, "boom", kind) == 1
    out, err = capsys.readouterr()
    assert out == "" and err == f"error: {ERRORS[kind]}\n"


@pytest.mark.parametrize("kind", sorted(BUGS))
def test_a_bug_is_not_an_error_line(cli, monkeypatch, capsys, kind) -> None:
    """A plain ValueError or KeyError from the code leaves the entry point as it was raised
    (Python prints its traceback and exits 1), not as a clean `error:` line."""
    monkeypatch.setattr(sys, "argv", [cli.__name__, "boom", kind])
    with pytest.raises(type(BUGS[kind])) as e:
        cli.main()
    assert e.value is BUGS[kind]
    assert "error:" not in capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(CLIS))
def test_a_bug_prints_its_traceback(name) -> None:
    code = (
        "import sys, click\n"
        f"from {CLIS[name].__name__} import cli, main\n"
        "@click.command('boom')\n"
        "def boom():\n"
        "    return {}['channels']\n"
        "cli.add_command(boom)\n"
        f"sys.argv = [{name!r}, 'boom']\n"
        "main()\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 1
    assert r.stderr.startswith("Traceback (most recent call last):"), r.stderr
    assert 'File "<string>", line 5, in boom' in r.stderr  # where the bug is
    assert r.stderr.strip().splitlines()[-1] == "KeyError: 'channels'"


def test_usage_errors_and_ctrl_c(cli, monkeypatch, capsys) -> None:
    assert main(cli, monkeypatch, "boom") == 2  # KIND missing
    assert "Missing argument 'KIND'" in capsys.readouterr().err
    monkeypatch.setitem(BUGS, "ctrl-c", KeyboardInterrupt())
    assert main(cli, monkeypatch, "boom", "ctrl-c") == 130
    stopped = "stopped by Ctrl-C" if cli is host.cli else "aborted"
    assert capsys.readouterr().err == f"\n{stopped}\n"  # click ends the ^C line first


@pytest.mark.parametrize(("signal", "code"), [("SIGTERM", 143), ("SIGHUP", 129)])
def test_the_host_says_which_signal_stopped_it(monkeypatch, capsys, signal, code) -> None:
    @click.command("boom")
    def boom() -> None:
        raise Terminated(signal)

    host.cli.cli.add_command(boom)
    try:
        assert main(host.cli, monkeypatch, "boom") == code
    finally:
        host.cli.cli.commands.pop("boom")
    assert capsys.readouterr().err == f"stopped by {signal}\n"


def test_real_commands_refuse_bad_input_in_one_line(monkeypatch, capsys, tmp_path) -> None:
    missing = tmp_path / "none.json"
    assert main(codesign.cli, monkeypatch, "check", str(missing)) == 1
    assert capsys.readouterr().err == f"error: {missing}: file not found\n"
    assert main(host.cli, monkeypatch, "valves", "--port", "/dev/null", "0x100") == 1
    assert capsys.readouterr().err == "error: valve mask 0x100 is outside 0..0xFF\n"


@pytest.mark.parametrize(
    "cls",
    [
        FileFormatError,
        TrussFormatError,
        PolicyFormatError,
        SettingError,
        UserError,
        SimulationError,
        ObservationError,
        SymmetryError,
        BuildSheetError,
        GrowthError,
        ClusterError,
        ClusterLost,
        WorkerMismatch,
        DeviceError,
        NoReplyError,
        HandshakeError,
        CommandRejected,
        LinkLost,
        DeviceFaulted,
        ProtocolError,
        EmulatorError,
        PlantLinkError,
        PlantMismatchError,
    ],
)
def test_our_error_types_derive_from_the_base(cls) -> None:
    assert issubclass(cls, TrussError)


def test_the_base_keeps_what_callers_catch() -> None:
    for cls in (FileFormatError, SettingError, SimulationError, SymmetryError):
        assert issubclass(cls, ValueError)
    assert issubclass(ClusterError, OSError)
    assert issubclass(EmulatorError, RuntimeError) and issubclass(PlantLinkError, RuntimeError)
    assert issubclass(UserError, click.ClickException)
    assert not issubclass(Terminated, Exception)  # SIGTERM is no error: `finally` blocks vent
