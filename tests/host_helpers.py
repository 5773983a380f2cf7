"""Helpers of the host end-to-end tests: start `truss-host sil`, collect its report lines,
run host commands."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "tests" / "data" / "small_policy.onnx"
SMALL = ROOT / "examples" / "small.json"
HARNESS = ROOT / "build" / "firmware" / "truss-fw-sim"
ELF = ROOT / "build" / "firmware" / "truss-fw.elf"
LINE = re.compile(r"^(PINS|RESET|RXEND) t_us=(\d+)(?: mask=0x([0-9a-fA-F]+))?(?: cause=(\S+))?")
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def truss_host() -> list[str]:
    exe = Path(sys.executable).with_name("truss-host")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("truss-host")
    return [found] if found else [sys.executable, "-m", "host.cli"]


@dataclass
class Report:
    kind: str
    t_us: int
    mask: int | None
    seen: float  # time.monotonic() when the test read the line


@dataclass
class Sil:
    """A running emulator: its port and the report lines it printed."""

    proc: subprocess.Popen
    port: str
    reports: list[Report] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)

    def pins(self) -> list[Report]:
        with self.cond:
            return [r for r in self.reports if r.kind == "PINS"]

    def masks(self) -> list[int]:
        return [r.mask for r in self.pins() if r.mask is not None]

    def wait_pins(self, pred, timeout: float, start: int = 0) -> Report | None:
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for r in [r for r in self.reports if r.kind == "PINS"][start:]:
                    if pred(r):
                        return r
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        time.sleep(0.05)
        return self.proc.returncode


def _read(sil: Sil) -> None:
    assert sil.proc.stdout is not None
    for line in sil.proc.stdout:
        now = time.monotonic()
        m = LINE.match(line)
        with sil.cond:
            sil.lines.append(line)
            if m:
                kind, t, mask, _ = m.groups()
                sil.reports.append(Report(kind, int(t), int(mask, 16) if mask else None, now))
            sil.cond.notify_all()


def start_sil(*args: str, stderr_path: Path | None = None) -> Sil:
    """`truss-host sil ARGS`, once it printed its pty path."""
    err = open(stderr_path, "w") if stderr_path else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(
        [*truss_host(), "sil", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=err,
        text=True,
        bufsize=1,
        env=ENV,
    )
    first: list[str] = []
    t = threading.Thread(target=lambda: first.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(30)
    if not first or not first[0].startswith("/"):
        proc.kill()
        raise RuntimeError(f"truss-host sil printed no port (got {first})")
    sil = Sil(proc, first[0].strip())
    threading.Thread(target=_read, args=(sil,), daemon=True).start()
    return sil


def host(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run a truss-host command to its end."""
    return subprocess.run(
        [*truss_host(), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=ENV,
    )


def _default_sigint() -> None:
    # A test suite started in the background by a non-interactive shell (`make test &`)
    # inherits SIGINT ignored, and so would the host, whose Python then never raises
    # KeyboardInterrupt: give the child the disposition a terminal's Ctrl-C meets.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def spawn_host(*args: str) -> subprocess.Popen:
    """Start a truss-host command without waiting for it (SIGINT at its default)."""
    return subprocess.Popen(
        [*truss_host(), *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        preexec_fn=_default_sigint,
    )


def step_masks(stdout: str) -> list[int]:
    """The acknowledged masks of a run's status lines, in order."""
    return [int(m, 16) for m in re.findall(r"^step \d+/\d+ mask 0x([0-9a-f]+)", stdout, re.M)]


def dedup(seq: list[int]) -> list[int]:
    out: list[int] = []
    for x in seq:
        if not out or out[-1] != x:
            out.append(x)
    return out


def is_subsequence(small: list[int], big: list[int]) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)
