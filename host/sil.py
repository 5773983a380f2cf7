"""SIL emulator: a valve board on a pseudo-terminal that moves a simulated truss.

`truss-host sil` opens a pty and prints its path as the first line of stdout, then speaks the
firmware's protocol on it (`host.sil_core.DeviceCore` mirrors firmware/core/device.c) and
drives the plant (`host.plant.Plant`) with the valve mask it holds, at `speed` times real time.
Its stdout is the same report stream as the simavr harness (firmware/sim/harness.c), so the
conformance suite reads either:

    /dev/pts/N                      the port, first line
    RESET t_us=<t> cause=<name>     the device came out of reset
    PINS t_us=<t> mask=0x<hh>       the valve outputs changed
    RXEND t_us=<t>                  a frame delimiter reached the parser

t is microseconds of wall-clock time since the emulator started, monotonic across resets.

Firmware-in-the-loop: with `firmware=ELF` the device is the real firmware running in the simavr
harness binary; the emulator relays the harness's report lines and moves the plant from its
PINS reports. Fault injection (drop, corrupt or delay bytes, go silent, reset) works in both
modes: in firmware mode the emulator then puts its own pty in front of the harness's.

Side channel: a Unix stream socket at `port_socket(port)`, which every emulator opens for
its port, and at `link_path` when given (`--link`). A client writes a line and gets one JSON
line back:

    info    {"format": "truss-sil-info/1", "port", "speed", "truss_hash", "truss_name",
             "channels_hash", "n_channels"}: what the plant is and how fast it runs, so that
             `truss-host run`/`play` refuse a policy or design of another truss or channel
             map and pace their loop at the emulator's speed, knowing only the port
    state   {"format": "truss-sil-state/1", "speed", "sim_time_s", "mask", "positions",
             "velocities", "rest_lengths", and the info's truss and channel hashes}: the
             plant's true state, so `truss-host run --observer plant` can observe the truss

Any other line is answered with `{"error": "..."}`. Why a socket beside the pty rather than
a field of the device's HELLO: the board's protocol describes a valve board, which knows
nothing of trusses or speeds; only the emulator does, so only the emulator says it.

Signals: SIGTERM, SIGINT and SIGHUP vent every valve and stop; SIGUSR1 resets the device (as
the reset button would); SIGUSR2 makes it go silent now (for `silent_for_s`, else for good).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
import tempfile
import termios
import time
import tty
from collections import deque
from pathlib import Path
from typing import TextIO

import numpy as np

from host.faults import Faults
from host.plant import Plant
from host.protocol import CHANNELS, RESET_CAUSES
from host.sil_core import RESET_EXTERNAL, RESET_POWER_ON, RESET_WATCHDOG, DeviceCore
from sim.errors import TrussError

STATE_FORMAT = "truss-sil-state/1"
INFO_FORMAT = "truss-sil-info/1"
WATCHDOG_S = 0.25  # the firmware's wdt_enable(WDTO_250MS): a stalled loop resets after this
TX_QUEUE = 8192  # bytes the device holds for a host that does not read (as the harness does)
PLANT_LAG_S = 0.005  # the plant is brought up to the wall clock at least this often
PLANT_BUDGET_S = 0.002  # compute per loop pass for the plant, so the wire is served meanwhile
MAX_LAG_S = 0.2  # simulated seconds (at least 50 ms of wall time) the plant may lag
CAUSE_NAMES = RESET_CAUSES  # reset cause -> the name in RESET report lines
DEFAULT_HARNESS = Path(__file__).resolve().parent.parent / "build" / "firmware" / "truss-fw-sim"


def port_socket(port: str) -> Path:
    """The side-channel socket of the emulator serving `port` (symlinks resolved, so a host
    that opens the port through a link finds it too)."""
    name = os.path.realpath(port).strip("/").replace("/", "-")
    return Path(tempfile.gettempdir()) / f"truss-sil-{name}.sock"


class EmulatorError(TrussError, RuntimeError):
    """The emulator cannot start or its firmware harness failed."""


class ByteChannel:
    """One direction of the wire with injected faults: bytes in, bytes out when they are due."""

    def __init__(self, faults: Faults, rng: np.random.Generator) -> None:
        self.f = faults
        self.rng = rng
        self.queue: deque[tuple[float, int]] = deque()
        self.free_at = 0.0

    def push(self, data: bytes, now: float) -> None:
        f = self.f
        if not (f.drop or f.corrupt or f.delay):
            t = max(now, self.free_at)
            self.queue.extend((t, b) for b in data)
            return
        u = self.rng.random((len(data), 3))
        bits = self.rng.integers(0, 8, len(data))
        for i, b in enumerate(data):
            if u[i, 0] < f.drop:
                continue
            if u[i, 1] < f.corrupt:
                b ^= 1 << int(bits[i])
            if u[i, 2] < f.delay:
                self.free_at = max(now, self.free_at) + f.delay_ms / 1000.0
            self.queue.append((max(now, self.free_at), b))

    def pop_due(self, now: float) -> bytes:
        out = bytearray()
        while self.queue and self.queue[0][0] <= now:
            out.append(self.queue.popleft()[1])
        return bytes(out)

    def next_due(self) -> float | None:
        return self.queue[0][0] if self.queue else None


def open_pty() -> tuple[int, int, str]:
    """A raw 115200-baud pty: (non-blocking master, slave kept open by us, slave path).
    Holding the slave open keeps the pty alive while clients come and go."""
    master, slave = os.openpty()
    tty.setraw(slave)
    attrs = termios.tcgetattr(slave)
    attrs[4] = attrs[5] = termios.B115200
    termios.tcsetattr(slave, termios.TCSANOW, attrs)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class Reports:
    """The report lines on stdout; a reader that went away stops the emulator."""

    def __init__(self, out: TextIO, t0: float) -> None:
        self.out = out
        self.t0 = t0
        self.broken = False

    def t_us(self, now: float) -> int:
        return int((now - self.t0) * 1e6)

    def line(self, text: str) -> None:
        try:
            self.out.write(text + "\n")
            self.out.flush()
        except (BrokenPipeError, ValueError, OSError):
            self.broken = True


class PythonDevice:
    """The firmware's state machine in-process, with its boot clock, watchdog stall and reset."""

    def __init__(self, reports: Reports, channels: int, board: int) -> None:
        self.reports = reports
        self.channels = channels
        self.board = board
        self.core = DeviceCore(RESET_POWER_ON, channels, board)
        self.boot = reports.t0
        self.stall_until: float | None = None

    def now_ms(self, now: float) -> int:
        return int((now - self.boot) * 1000.0)

    @property
    def mask(self) -> int:
        return self.core.mask

    def feed(self, data: bytes, now: float) -> bytes:
        """Received bytes -> reply bytes. A stalled device loses what it receives."""
        if self.stall_until is not None:
            return b""
        out = bytearray()
        ms = self.now_ms(now)
        for b in data:
            if b == 0:
                self.reports.line(f"RXEND t_us={self.reports.t_us(now)}")
            out += self.core.rx_byte(b, ms)
            if self.core.stall_requested:
                self.stall_until = now + WATCHDOG_S
                break
        return bytes(out)

    def tick(self, now: float) -> float:
        """Run the device's timers up to `now`; returns when its outputs last changed (the
        deadman trips at its deadline in device time even when this process woke late)."""
        if self.stall_until is not None and now >= self.stall_until:
            at = self.stall_until
            self.reset(at, RESET_WATCHDOG)
            return at
        if self.stall_until is None:
            due = self.core.deadline_ms()
            if due is not None and self.now_ms(now) >= due:
                self.core.tick(due)
                return self.boot + due / 1000.0
        return now

    def deadline(self) -> float | None:
        if self.stall_until is not None:
            return self.stall_until
        d = self.core.deadline_ms()
        return None if d is None else self.boot + d / 1000.0

    def reset(self, now: float, cause: int) -> None:
        self.core = DeviceCore(cause, self.channels, self.board)
        self.boot = now
        self.stall_until = None
        self.reports.line(f"RESET t_us={self.reports.t_us(now)} cause={CAUSE_NAMES[cause]}")

    def vent(self) -> None:
        self.core.mask = 0

    def close(self) -> None:
        pass


class FirmwareDevice:
    """The real firmware ELF in the simavr harness; its PINS reports drive the plant."""

    PINS = re.compile(r"PINS t_us=\d+ mask=0x([0-9a-fA-F]+)")

    def __init__(self, reports: Reports, elf: str, harness: str | None, proxy: bool) -> None:
        self.reports = reports
        exe = harness or str(DEFAULT_HARNESS)
        if not os.access(exe, os.X_OK):
            raise EmulatorError(f"no simavr harness at {exe} (build it with `make firmware`)")
        if not os.path.exists(elf):
            raise EmulatorError(f"no firmware ELF at {elf} (build it with `make firmware`)")
        self.proc = subprocess.Popen([exe, elf], stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
        assert self.proc.stdout is not None
        self.out_fd = self.proc.stdout.fileno()
        first = self.proc.stdout.readline().decode().strip()
        if not first.startswith("/"):
            self.proc.kill()
            raise EmulatorError(f"the harness did not report a pty (got {first!r})")
        self.harness_port = first
        os.set_blocking(self.out_fd, False)
        self._partial = b""
        self.mask = 0
        self.fd: int | None = None
        if proxy:
            self.fd = os.open(first, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            tty.setraw(self.fd)

    def read_reports(self) -> bool:
        """Relay the harness's report lines and track its pins; False once it has exited."""
        try:
            chunk = os.read(self.out_fd, 65536)
        except BlockingIOError:
            return True
        if not chunk:
            return False
        data = self._partial + chunk
        *lines, self._partial = data.split(b"\n")
        for raw in lines:
            text = raw.decode(errors="replace").strip()
            m = self.PINS.match(text)
            if m:
                self.mask = int(m.group(1), 16)
            if text:
                self.reports.line(text)
        return True

    def vent(self) -> None:
        """The harness's board vents through its gate pull-downs when it stops."""

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(2.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.read_reports()


class Emulator:
    """The emulator's single-threaded event loop: wire, device, plant and side channel."""

    def __init__(
        self,
        plant: Plant,
        speed: float = 1.0,
        faults: Faults | None = None,
        link_path: str | None = None,
        out: TextIO | None = None,
        board_channels: int = CHANNELS,
        board: int = 1,
        firmware: str | None = None,
        harness: str | None = None,
    ) -> None:
        if speed <= 0:
            raise EmulatorError(f"speed must be positive, got {speed}")
        self.plant = plant
        self.speed = speed
        self.faults = faults or Faults()
        self.t0 = time.monotonic()
        self.reports = Reports(out or sys.stdout, self.t0)
        rng = np.random.default_rng(self.faults.seed)
        self.rx = ByteChannel(self.faults, rng)
        self.tx = ByteChannel(self.faults, rng)
        self.pending_tx = bytearray()  # device -> host bytes the pty did not take yet
        self.pending_fw = bytearray()  # host -> harness bytes (firmware mode with a proxy)
        self.stop_requested = False
        self.reset_requested = False
        self._reset_done = False
        self.silent_from: float | None = None  # set by SIGUSR2
        self.plant_wall_s = 0.0
        self.slip_s = 0.0
        self.step_cost_s = 5e-5
        self.warned_slow = False
        self.device: PythonDevice | FirmwareDevice
        self.master = self.slave = None
        if firmware and self.faults.reset_after_s is not None:
            raise EmulatorError("--reset-after is not available with --firmware")
        if firmware:
            self.device = FirmwareDevice(self.reports, firmware, harness, self.faults.on_wire)
            if self.faults.on_wire:
                self.master, self.slave, self.port = open_pty()
            else:
                self.port = self.device.harness_port
        else:
            self.device = PythonDevice(self.reports, board_channels, board)
            self.master, self.slave, self.port = open_pty()
        self.link_path = link_path
        self.socket_paths = [str(port_socket(self.port))] + ([link_path] if link_path else [])
        self.servers: list[socket.socket] = []
        self.clients: dict[int, tuple[socket.socket, bytearray]] = {}
        for path in self.socket_paths:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
            server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            server.bind(path)
            server.listen(4)
            server.setblocking(False)
            self.servers.append(server)

    # --------------------------------------------------------------- helpers
    def sim_target(self, now: float) -> float:
        """Plant time due at `now`: speed x wall time, less what the plant could not keep up."""
        return (now - self.t0) * self.speed - self.slip_s

    def _sync_plant(self, now: float, budget_s: float = PLANT_BUDGET_S) -> None:
        """Advance the plant toward its due time, spending at most about `budget_s` of compute.
        A plant more than MAX_LAG_S behind lets its clock slip (it runs slower than `speed`)."""
        behind = self.sim_target(now) - self.plant.sim.time
        max_lag = max(MAX_LAG_S, 0.05 * self.speed)
        if behind > max_lag:
            self.slip_s += behind - max_lag
            if not self.warned_slow and self.slip_s > 0.02 * self.sim_target(now):
                self.warned_slow = True
                print(
                    f"truss-host sil: the plant cannot keep up with --speed {self.speed:g}; "
                    "it runs slower (see the real-time factor at exit)",
                    file=sys.stderr,
                    flush=True,
                )
        steps = max(1, int(budget_s / self.step_cost_s))
        t = time.perf_counter()
        n = self.plant.advance_to(self.sim_target(now), steps)
        if n:
            spent = time.perf_counter() - t
            self.plant_wall_s += spent
            self.step_cost_s = 0.8 * self.step_cost_s + 0.2 * spent / n

    def plant_behind(self, now: float) -> bool:
        return self.sim_target(now) - self.plant.sim.time >= self.plant.sim.dt

    def _apply_mask(self, now: float) -> None:
        """Bring the plant up to now, then switch its valves when the device's mask changed."""
        mask = self.device.mask
        if mask != self.plant.mask:
            self._sync_plant(now)
            self.plant.set_mask(mask)
            if isinstance(self.device, PythonDevice):
                self.reports.line(f"PINS t_us={self.reports.t_us(now)} mask=0x{mask:02x}")

    def _silent(self, now: float) -> bool:
        f = self.faults
        start = self.silent_from
        if start is None and f.silent_after_s is not None:
            start = self.t0 + f.silent_after_s
        if start is None or now < start:
            return False
        return f.silent_for_s is None or now - start < f.silent_for_s

    def _write_host(self) -> None:
        if self.master is None or not self.pending_tx:
            return
        try:
            n = os.write(self.master, self.pending_tx)
            del self.pending_tx[:n]
        except BlockingIOError:
            pass
        if len(self.pending_tx) > TX_QUEUE:
            del self.pending_tx[: len(self.pending_tx) - TX_QUEUE]

    def info(self) -> dict:
        """The side channel's `info` reply: what the plant is and how fast it runs."""
        return {
            "format": INFO_FORMAT,
            "port": self.port,
            "speed": self.speed,
            **self.plant.identity(),
        }

    def _reply(self, request: bytes) -> dict:
        if request == b"state":
            ident = self.plant.identity()
            return {
                "format": STATE_FORMAT,
                "speed": self.speed,
                "truss_hash": ident["truss_hash"],
                "channels_hash": ident["channels_hash"],
                **self.plant.state(),
            }
        if request == b"info":
            return self.info()
        return {"error": f"unknown request {request[:40]!r}; send 'state' or 'info'"}

    def _serve_link(self, readable: list) -> None:
        for server in self.servers:
            if server in readable:
                with contextlib.suppress(BlockingIOError):
                    conn, _ = server.accept()
                    conn.setblocking(False)
                    self.clients[conn.fileno()] = (conn, bytearray())
        for fd, (conn, buf) in list(self.clients.items()):
            if conn not in readable:
                continue
            try:
                data = conn.recv(4096)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:
                conn.close()
                del self.clients[fd]
                continue
            buf += data
            while b"\n" in buf:
                line, _, rest = bytes(buf).partition(b"\n")
                buf[:] = rest
                reply = self._reply(line.strip())
                with contextlib.suppress(OSError):
                    conn.setblocking(True)
                    conn.sendall((json.dumps(reply) + "\n").encode())
                    conn.setblocking(False)

    # ------------------------------------------------------------------ loop
    def run(self) -> int:
        """Serve until a signal or a broken stdout; returns the exit code."""
        handlers = {}
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            handlers[sig] = signal.signal(sig, self._on_stop)
        handlers[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, self._on_reset)
        handlers[signal.SIGUSR2] = signal.signal(signal.SIGUSR2, self._on_silence)
        code = 0
        try:
            self.reports.line(self.port)
            if isinstance(self.device, PythonDevice):
                self.reports.line("RESET t_us=0 cause=power_on")
            code = self._loop()
        finally:
            self.shutdown()
            for sig, h in handlers.items():
                signal.signal(sig, h)
        return code

    def _on_stop(self, signum: int, frame: object) -> None:
        self.stop_requested = True

    def _on_reset(self, signum: int, frame: object) -> None:
        self.reset_requested = True

    def _on_silence(self, signum: int, frame: object) -> None:
        self.silent_from = time.monotonic()

    def _loop(self) -> int:
        fw = self.device if isinstance(self.device, FirmwareDevice) else None
        step_wall = self.plant.sim.dt / self.speed
        while not self.stop_requested and not self.reports.broken:
            now = time.monotonic()
            wake = [now + max(PLANT_LAG_S, step_wall)]
            for t in (self.rx.next_due(), self.tx.next_due()):
                if t is not None:
                    wake.append(t)
            if isinstance(self.device, PythonDevice):
                d = self.device.deadline()
                if d is not None:
                    wake.append(d)
            f = self.faults
            if f.reset_after_s is not None and not self._reset_done:
                wake.append(self.t0 + f.reset_after_s)
            timeout = max(0.0, min(wake) - now)
            if self.pending_tx or self.pending_fw:
                timeout = min(timeout, 0.001)
            if self.plant_behind(now):
                timeout = 0.0
            fds: list = [] if self.master is None else [self.master]
            if fw is not None:
                fds.append(fw.out_fd)
                if fw.fd is not None:
                    fds.append(fw.fd)
            fds.extend(self.servers)
            fds.extend(c for c, _ in self.clients.values())
            try:
                readable, _, _ = select.select(fds, [], [], timeout)
            except InterruptedError:
                continue
            now = time.monotonic()
            if fw is not None and fw.out_fd in readable and not fw.read_reports():
                raise EmulatorError(f"the firmware harness exited with code {fw.proc.wait()}")
            if self.master is not None and self.master in readable:
                try:
                    self.rx.push(os.read(self.master, 4096), now)
                except BlockingIOError:
                    pass
                except OSError as e:
                    if e.errno != errno.EIO:
                        raise
            if fw is not None and fw.fd is not None and fw.fd in readable:
                with contextlib.suppress(BlockingIOError):
                    self.tx.push(os.read(fw.fd, 4096), now)
            if self.reset_requested or (
                f.reset_after_s is not None
                and not self._reset_done
                and now - self.t0 >= f.reset_after_s
            ):
                self._reset_done = self._reset_done or not self.reset_requested
                self.reset_requested = False
                self._reset(now)
            incoming = self.rx.pop_due(now)
            if fw is None:
                assert isinstance(self.device, PythonDevice)
                if incoming:
                    self.tx.push(self.device.feed(incoming, now), now)
                self._apply_mask(now)
                self._apply_mask(self.device.tick(now))
            elif fw.fd is not None:
                self.pending_fw += incoming
                if self.pending_fw:
                    with contextlib.suppress(BlockingIOError):
                        del self.pending_fw[: os.write(fw.fd, self.pending_fw)]
            self._apply_mask(now)
            outgoing = self.tx.pop_due(now)
            if outgoing and not self._silent(now):
                self.pending_tx += outgoing
            self._write_host()
            self._serve_link(readable)
            self._sync_plant(now)
        return 0

    def _reset(self, now: float) -> None:
        if isinstance(self.device, PythonDevice):
            self.device.reset(now, RESET_EXTERNAL)
        else:
            print("truss-host sil: reset is not available with --firmware", file=sys.stderr)

    def realtime_factor(self) -> float:
        """Simulated plant seconds per second of plant compute so far (the speed it could do)."""
        return self.plant.sim.time / self.plant_wall_s if self.plant_wall_s else float("inf")

    def achieved_speed(self) -> float:
        """Simulated plant seconds per wall second since the start."""
        wall = time.monotonic() - self.t0
        return self.plant.sim.time / wall if wall > 0 else 0.0

    def shutdown(self) -> None:
        """Vent every valve, report it, close everything."""
        now = time.monotonic()
        self.device.vent()
        self._apply_mask(now)
        self.device.close()
        for conn, _ in self.clients.values():
            conn.close()
        self.clients.clear()
        for server, path in zip(self.servers, self.socket_paths, strict=True):
            server.close()
            with contextlib.suppress(OSError):
                os.unlink(path)
        self.servers, self.socket_paths = [], []
        for fd in (self.master, self.slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = None
