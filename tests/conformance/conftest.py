"""Targets of the protocol conformance suite, chosen with ``pytest --target``.

A process target is a command line that prints the pty to open as its first stdout line,
then report lines (the contract in firmware/README.md):

    PINS t_us=<us> mask=0x<hh>     valve pins changed (bit i = channel i)
    RESET t_us=<us> cause=<name>   the device came out of reset
    RXEND t_us=<us>                a frame delimiter reached the device

Adding a target is one entry in TARGETS.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from host.device import DeviceClient

ROOT = Path(__file__).resolve().parents[2]
FW_BUILD = ROOT / "build" / "firmware"
HARNESS = FW_BUILD / "truss-fw-sim"
ELF = FW_BUILD / "truss-fw.elf"


def _truss_host() -> list[str]:
    exe = Path(sys.executable).with_name("truss-host")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("truss-host")
    return [found] if found else [sys.executable, "-c", "from host.cli import main; main()"]


def _firmware_ready() -> str | None:
    if not (HARNESS.exists() and ELF.exists()):
        subprocess.run(["make", "-C", str(ROOT / "firmware"), "all"], check=False)
    if not (HARNESS.exists() and ELF.exists()):
        pytest.fail(f"{HARNESS} or {ELF} missing and `make -C firmware all` did not build them")
    return None


def _sil_ready() -> str | None:
    if not (ROOT / "host" / "sil.py").exists():
        return "host/sil.py does not exist yet"
    return None


@dataclass(frozen=True)
class ProcessTarget:
    """A target started from a command line; ready() returns a reason to skip, or None."""

    command: tuple[str, ...] | None
    ready: object


TARGETS = {
    "firmware": ProcessTarget(lambda: [str(HARNESS), str(ELF)], _firmware_ready),
    "sil": ProcessTarget(
        lambda: [*_truss_host(), "sil", "--truss", "examples/small.json"], _sil_ready
    ),
}

LINE = re.compile(r"^(PINS|RESET|RXEND) t_us=(\d+)(?: mask=0x([0-9a-fA-F]+))?(?: cause=(\S+))?")


@dataclass(frozen=True)
class Event:
    kind: str
    t_us: int
    mask: int | None = None
    cause: str | None = None


@dataclass
class Reports:
    """Report lines of a process target, collected by a reader thread."""

    events: list[Event] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)

    def add(self, ev: Event) -> None:
        with self.cond:
            self.events.append(ev)
            self.cond.notify_all()

    def snapshot(self) -> list[Event]:
        with self.cond:
            return list(self.events)

    def wait_for(self, pred, timeout: float, start: int = 0) -> Event | None:
        """First event at index >= start satisfying pred, waiting up to timeout seconds."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for ev in self.events[start:]:
                    if pred(ev):
                        return ev
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)

    def pins(self) -> list[Event]:
        return [e for e in self.snapshot() if e.kind == "PINS"]

    def mask(self) -> int:
        """Valve pins as last reported (0 before any report: vented at power-on)."""
        p = self.pins()
        return p[-1].mask if p else 0


@dataclass
class Target:
    """What a test gets: a connected client, and the pin reports when the target has them."""

    name: str
    client: DeviceClient
    reports: Reports | None
    port: str

    def new_client(self) -> DeviceClient:
        return DeviceClient(self.port)


def _reader(stream, reports: Reports, log: list[str]) -> None:
    for line in stream:
        log.append(line)
        m = LINE.match(line)
        if m:
            kind, t, mask, cause = m.groups()
            reports.add(Event(kind, int(t), int(mask, 16) if mask else None, cause))


@pytest.fixture
def target(request, tmp_path):
    name = request.config.getoption("--target")
    if name == "board":
        port = request.config.getoption("--port")
        if not port:
            pytest.skip("--target board needs --port")
        client = DeviceClient(port)
        client.connect(attempts=40)
        client.clear()
        client.config(500)
        client.set_valves(0)
        yield Target("board", client, None, port)
        client.close()
        return

    spec = TARGETS[name]
    reason = spec.ready()
    if reason:
        pytest.skip(reason)
    stderr = open(tmp_path / f"{name}.stderr", "w")
    proc = subprocess.Popen(
        spec.command(),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=stderr,
        text=True,
        bufsize=1,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    first: list[str] = []
    t = threading.Thread(target=lambda: first.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(15)
    if not first or not first[0].strip():
        proc.kill()
        pytest.fail(f"{name} target printed no pty path (stderr in {stderr.name})")
    port = first[0].strip()
    reports, log = Reports(), []
    threading.Thread(target=_reader, args=(proc.stdout, reports, log), daemon=True).start()
    client = DeviceClient(port)
    try:
        client.connect()
        yield Target(name, client, reports, port)
    finally:
        try:
            client.close()
        finally:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
            stderr.close()


@pytest.fixture
def reports(target) -> Reports:
    """Pin reports; tests that need them are skipped on a target without (a real board)."""
    if target.reports is None:
        pytest.skip(f"target {target.name} does not report pins")
    return target.reports
