"""The device link the runner uses: `DeviceClient` plus what a long run needs.

- a reader thread that drains the port all the time, so replies are read while commands are
  written and a vanished port is noticed at once;
- a keep-alive thread that sends STATUS (one try, so it never holds up a command) whenever
  the link has been quiet for a tenth of the deadman timeout: ten chances per timeout, so
  even a line losing 40 % of frames trips the deadman less than once in 10^4 timeouts. It
  also notices a device reset (uptime going backwards) and a latched fault;
- reconnection: when the port disappears, the link says so and tries to reopen it and redo
  HELLO for `reconnect_s` seconds; it resumes only when the device holds no latched fault;
- `vent_on_exit`: SIGTERM and SIGHUP become exceptions, so every exit path (end, Ctrl-C,
  SIGTERM, an exception) runs the same `finally` that vents every valve before the port
  closes. SIGKILL cannot be caught: then the device's deadman vents by itself.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import serial

from host import protocol as P
from host.device import DeviceClient, DeviceError, NoReplyError

RECONNECT_S = 3.0
"""Seconds a link tries to reopen a port that disappeared, unless told otherwise."""


class LinkLost(DeviceError):
    """The port disappeared and did not come back within the reconnect time."""


class DeviceFaulted(DeviceError):
    """The device latched a fault (deadman, ESTOP, watchdog) and vented its valves."""


class Terminated(BaseException):
    """SIGTERM or SIGHUP arrived; raised in the main thread so `finally` blocks run."""


@dataclass
class LinkHealth:
    """Counters for the status line and the recording."""

    last_rtt_ms: float = 0.0
    keepalives: int = 0
    reconnects: int = 0
    device: P.StatusInfo | None = None
    device_at: float = 0.0  # monotonic time of the last STATUS


class DeviceLink(DeviceClient):
    """A DeviceClient with a reader thread, keep-alive and reconnection."""

    def __init__(
        self,
        url: str,
        *,
        reconnect_s: float = RECONNECT_S,
        keepalive_s: float | None = None,
        reply_timeout: float = 0.05,
        retries: int = 20,
        on_note: Callable[[str], None] | None = None,
    ) -> None:
        super().__init__(url, reply_timeout=reply_timeout, retries=retries)
        self.reconnect_s = reconnect_s
        self.keepalive_s = keepalive_s
        self.health = LinkHealth()
        self.on_note = on_note or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self._cond = threading.Condition()
        self._mailbox: dict[int, P.Message] = {}  # replies by seq, read by the reader thread
        self._lost: Exception | None = None
        self._reader: threading.Thread | None = None
        self._reading = False
        self._keeper: threading.Thread | None = None
        self._keeping = threading.Event()
        self._last_request = 0.0
        self._uptime_ms = 0
        self._background_error: DeviceError | None = None
        self.required_channels = 0
        self._deadman_restore: int | None = None
        self._deadman_ms: int | None = None  # this session's deadman, when set_deadman chose it

    def note(self, msg: str) -> None:
        self.on_note(msg)

    # --------------------------------------------------------------- reading
    def open(self) -> None:
        super().open()
        self._lost = None
        if self._reader is None:
            self._reading = True
            self._reader = threading.Thread(target=self._read_loop, name="link-reader", daemon=True)
            self._reader.start()

    def _read_loop(self) -> None:
        port = self._port
        while self._reading and port is not None:
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                with self._cond:
                    if self._reading:
                        self._lost = exc
                    self._cond.notify_all()
                return
            if not data:
                continue
            for raw in self._splitter.feed(data):
                try:
                    frame, msg = P.decode_message(raw)
                except P.ProtocolError:
                    self.stats.bad_frames += 1
                    continue
                with self._cond:
                    self._mailbox[frame.seq] = msg
                    self._cond.notify_all()

    def _stop_reader(self) -> None:
        self._reading = False
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(1.0)
        self._reader = None

    def _await(self, seq: int, deadline: float) -> P.Message | None:
        with self._cond:
            while seq not in self._mailbox and self._lost is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            if self._lost is not None:
                raise LinkLost(f"{self.url}: the port went away ({self._lost})")
            return self._mailbox.pop(seq)

    def _write(self, data: bytes) -> None:
        """Write, first dropping replies nobody awaits any more (they count as stale)."""
        with self._cond:
            self.stats.stale_replies += len(self._mailbox)
            self._mailbox.clear()
        if self._lost is not None:
            raise LinkLost(f"{self.url}: the port went away ({self._lost})")
        try:
            super()._write(data)
        except DeviceError as exc:
            raise LinkLost(str(exc)) from None

    # ------------------------------------------------------------ handshake
    def connect(self, attempts: int = 30, interval: float = 0.1, channels: int = 0) -> P.HelloInfo:
        """HELLO (see DeviceClient.connect) and, when `channels` > 0, refuse a device with
        fewer valve outputs than the truss has channels."""
        if channels:
            self.required_channels = channels
        info = super().connect(attempts, interval)
        if info.channels < self.required_channels:
            raise DeviceError(
                f"{self.url}: the device drives {info.channels} valves, the truss needs "
                f"{self.required_channels} channels"
            )
        if self.keepalive_s is None:
            self.keepalive_s = info.deadman_ms / 10000.0
        return info

    def request(self, msg: P.Message, expect: type, retries: int | None = None, **kw: Any) -> Any:
        """DeviceClient.request, reconnecting once when the port went away."""
        with self._lock:
            self._last_request = time.monotonic()
            t0 = time.perf_counter()
            try:
                reply = super().request(msg, expect, retries, **kw)
            except LinkLost as exc:
                if self.reconnect_s <= 0 or isinstance(msg, P.Hello):
                    raise
                self._reconnect(exc)
                reply = super().request(msg, expect, retries, **kw)
            rtt = (time.perf_counter() - t0) * 1000.0
            h = self.health
            h.last_rtt_ms = rtt
            if isinstance(reply, P.StatusInfo):
                self._check_status(reply)
            return reply

    def _check_status(self, st: P.StatusInfo) -> None:
        if st.uptime_ms < self._uptime_ms:
            self.note(
                f"{self.url}: the device reset (uptime {self._uptime_ms} -> {st.uptime_ms} ms)"
            )
        self._uptime_ms = st.uptime_ms
        self.health.device = st
        self.health.device_at = time.monotonic()

    def refresh_status(self, max_age_s: float = 0.5) -> None:
        """Ask for STATUS when the last one is older than `max_age_s` (for the counters)."""
        if time.monotonic() - self.health.device_at > max_age_s:
            with contextlib.suppress(NoReplyError):
                self.status()

    def _reconnect(self, why: Exception) -> None:
        """Reopen the port and redo HELLO until reconnect_s passes; refuse a faulted device."""
        self.note(f"{self.url}: link lost ({why}); reconnecting for up to {self.reconnect_s:g} s")
        self.release_port()
        deadline = time.monotonic() + self.reconnect_s
        last: Exception = why
        while time.monotonic() < deadline:
            try:
                self.connect(attempts=3, interval=0.05)
                st = super().request(P.Status(), P.StatusInfo)
            except DeviceError as exc:
                last = exc
                self.release_port()
                time.sleep(0.2)
                continue
            self.health.reconnects += 1
            self._uptime_ms = st.uptime_ms
            self.health.device = st
            self.note(f"{self.url}: reconnected")
            if st.faults:
                raise DeviceFaulted(
                    f"{self.url}: reconnected, but the device latched "
                    f"{', '.join(P.fault_names(st.faults))} and vented while the link was down"
                )
            if self._deadman_ms is not None and st.deadman_ms != self._deadman_ms:
                self.config(self._deadman_ms)  # a board that reset forgot this session's
            return
        dm = self.info.deadman_ms if self.info else P.DEADMAN_DEFAULT_MS
        raise LinkLost(
            f"lost the device on {self.url} and could not reconnect within "
            f"{self.reconnect_s:g} s ({last}); the board vents by itself {dm} ms after the "
            f"last command"
        )

    def release_port(self) -> None:
        """Stop the reader and close the port without venting (nothing to vent, or no port)."""
        self._stop_reader()
        port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def take_control(self, clear: bool = False) -> None:
        """Start a session: a deadman fault left by an earlier session (the board vented when
        that host went quiet) is cleared; ESTOP and watchdog faults only with `clear`.
        Retries long: STATUS is the longest reply, the first to be lost on a noisy line."""
        st = self.request(P.Status(), P.StatusInfo, retries=100)
        if not st.faults:
            return
        names = ", ".join(P.fault_names(st.faults))
        if st.faults & ~P.FAULT_DEADMAN and not clear:
            raise DeviceFaulted(
                f"{self.url}: the device has {names} latched (valves vented); find out why, "
                "then give --clear to clear it"
            )
        self.clear()
        self.note(f"{self.url}: cleared the latched {names} fault of an earlier session")

    def set_deadman(self, ms: int) -> None:
        """CONFIG the deadman timeout for this session (restored at close); the keep-alive
        period follows it."""
        before = self.request(P.Status(), P.StatusInfo, retries=100).deadman_ms
        self.config(ms)
        self._deadman_ms = ms
        if self._deadman_restore is None:
            self._deadman_restore = before
        self.keepalive_s = ms / 10000.0

    # ------------------------------------------------------------ keep-alive
    def start_keepalive(self) -> None:
        """Feed the deadman from a thread whenever the link has been quiet."""
        if self._keeper is not None:
            return
        self._keeping.set()
        self._keeper = threading.Thread(target=self._keep_loop, name="link-keepalive", daemon=True)
        self._keeper.start()

    def stop_keepalive(self) -> None:
        self._keeping.clear()
        if self._keeper is not None:
            self._keeper.join(2.0)
            self._keeper = None

    def _keep_loop(self) -> None:
        period = self.keepalive_s or 0.1
        while self._keeping.is_set():
            time.sleep(period / 2)
            if time.monotonic() - self._last_request < period:
                continue
            try:
                st = self.request(P.Status(), P.StatusInfo, retries=0)
            except NoReplyError:  # a noisy line lost this keep-alive; the next one tries again
                continue
            except DeviceError as exc:
                self._background_error = exc
                return
            self.health.keepalives += 1
            if st.faults and self._background_error is None:
                self._background_error = DeviceFaulted(
                    f"{self.url}: the device latched {', '.join(P.fault_names(st.faults))} "
                    "and vented every valve"
                )

    def check(self) -> None:
        """Raise what the keep-alive thread found (a lost link or a latched fault)."""
        err, self._background_error = self._background_error, None
        if err is not None:
            raise err

    # --------------------------------------------------------------- closing
    def vent(self) -> bool:
        """Send SET_VALVES 0 until acknowledged; False when the device cannot confirm it."""
        if self._port is None:
            return False
        try:
            with self._lock:
                saved, self.reconnect_s = self.reconnect_s, 0.0
                try:
                    return self.set_valves(0).mask == 0
                finally:
                    self.reconnect_s = saved
        except DeviceError:
            return False

    def close(self) -> None:
        """Stop keep-alive, vent every valve, close the port."""
        self.stop_keepalive()
        if self._port is not None and not self.vent():
            dm = self.info.deadman_ms if self.info else P.DEADMAN_DEFAULT_MS
            self.note(
                f"{self.url}: could not confirm the valves vented; the board vents by itself "
                f"{dm} ms after the last command"
            )
        elif self._deadman_restore is not None:
            with contextlib.suppress(DeviceError):
                self.config(self._deadman_restore)
        self.release_port()


@contextlib.contextmanager
def vent_on_exit(link: DeviceLink) -> Iterator[DeviceLink]:
    """Connected link whose valves are vented on every exit path; SIGTERM/SIGHUP raise
    `Terminated` in the main thread so the venting `finally` runs, and while it runs further
    SIGINT/SIGTERM/SIGHUP are ignored so a second Ctrl-C cannot cut the venting short."""

    def _raise(signum: int, frame: object) -> None:
        raise Terminated(signal.Signals(signum).name)

    main = threading.current_thread() is threading.main_thread()
    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    old = {sig: signal.getsignal(sig) for sig in stops} if main else {}
    if main:
        for sig in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, _raise)
    try:
        yield link
    finally:
        if main:
            for sig in stops:
                signal.signal(sig, signal.SIG_IGN)
        try:
            link.close()
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)
