"""The project's error types: `TrussError` is the base of every error whose message is meant
for the user (a bad option, file, truss, channel map, device answer or emulator), one line that
names what is wrong (the file, the option, the part). Any other exception is a bug, and both
command lines let its traceback through (`sim.cli_errors.run_cli`).

An error that callers catch as `ValueError`, `OSError` or `RuntimeError` derives from that
too (`SettingError(TrussError, ValueError)`). Standard library only: the host's protocol
codec, which the firmware's header generator imports with a bare `python3`, derives from it.
"""

from __future__ import annotations


class TrussError(Exception):
    """An error the user can act on; a command line prints it as `error: ...`, exit code 1."""


class SettingError(TrussError, ValueError):
    """A setting (an option, a config field, a task or rule name) is out of range or unknown."""
