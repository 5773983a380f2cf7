"""A minimal client for the valve board (firmware/PROTOCOL.md) over any pyserial URL.

``DeviceClient("/dev/ttyACM0")``, a pty of the firmware emulator or the SIL emulator, or
``socket://host:port`` all work (``serial.serial_for_url``). One request is in flight at a
time: each command gets the next sequence number, is retransmitted unchanged when its reply
does not come or says the frame was cut on the way (ERROR bad_length with the command's own
length; every command is idempotent, so a duplicate is harmless), and replies whose sequence
number is not the one awaited are dropped as stale.

Thread safety: ``request`` holds a lock, so a keep-alive thread may share the client.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import TypeVar

import serial

from host import protocol as P
from sim.errors import SettingError, TrussError

M = TypeVar("M", bound=P.Message)

try:  # pyserial drains a POSIX port with termios, whose error is no SerialException
    import termios

    PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, termios.error)
except ImportError:  # Windows
    PORT_ERRORS = (serial.SerialException,)

DEFAULT_BAUD = 115200


class DeviceError(TrussError):
    """Talking to the valve board failed."""


class NoReplyError(DeviceError):
    """The device did not answer a command, even after retransmissions."""


class HandshakeError(DeviceError):
    """HELLO failed or the device speaks another protocol or message-definition set."""


class CommandRejected(DeviceError):
    """The device answered a command with ERROR."""

    def __init__(self, command: str, error: P.Error, port: str):
        self.command = command
        self.error = error
        detail = f" (detail {error.detail})" if error.detail else ""
        if error.code_name == "fault_latched":
            detail = f" (latched: {', '.join(P.fault_names(error.detail))}; send CLEAR)"
        super().__init__(f"{port}: device rejected {command}: {error.code_name}{detail}")


@dataclass
class LinkStats:
    """What the client saw on the link, for logs and tests."""

    sent: int = 0
    retransmits: int = 0
    stale_replies: int = 0
    bad_frames: int = 0
    damaged: int = 0  # commands the device got cut short (bad_length, our length): sent again


class DeviceClient:
    """Request/reply client. Use ``with DeviceClient(url) as dev: dev.set_valves(0b101)``."""

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = DEFAULT_BAUD,
        reply_timeout: float = 0.1,
        retries: int = 3,
        expected_hash: int = P.DEFINITION_HASH,
    ):
        self.url = url
        self.baudrate = baudrate
        self.reply_timeout = reply_timeout
        self.retries = retries
        self.expected_hash = expected_hash
        self.stats = LinkStats()
        self.info: P.HelloInfo | None = None
        self._port: serial.SerialBase | None = None
        self._splitter = P.FrameSplitter()
        self._seq = 0
        self._lock = threading.RLock()

    # ------------------------------------------------------------ connection

    def open(self) -> None:
        """Opens the port (without the handshake); connect() calls it."""
        if self._port is not None:
            return
        try:
            self._port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.01)
        except (serial.SerialException, ValueError) as exc:
            raise DeviceError(f"cannot open {self.url}: {exc}") from None

    def connect(self, attempts: int = 30, interval: float = 0.1) -> P.HelloInfo:
        """Opens the port, resynchronises the framing and polls HELLO until the device answers.

        A board that resets when the port opens (Arduino auto-reset) answers once its
        bootloader hands over; attempts * (reply time + interval) bounds the wait."""
        self.open()
        with self._lock:
            self._port.reset_input_buffer()
            self._splitter = P.FrameSplitter()
            last: Exception | None = None
            for _ in range(attempts):
                self._write(P.DELIMITER)  # ends any half-sent frame on the device side
                try:
                    info = self.request(P.Hello(), P.HelloInfo, retries=0)
                    break
                except NoReplyError as exc:
                    last = exc
                    time.sleep(interval)
            else:
                raise HandshakeError(
                    f"{self.url}: no HELLO reply after {attempts} attempts ({last})"
                )
        if info.protocol != P.PROTOCOL_VERSION:
            raise HandshakeError(
                f"{self.url}: device speaks protocol {info.protocol}, this host speaks "
                f"{P.PROTOCOL_VERSION}; flash matching firmware"
            )
        if info.definition_hash != self.expected_hash:
            raise HandshakeError(
                f"{self.url}: device message-definition hash 0x{info.definition_hash:08x} "
                f"differs from this host's 0x{self.expected_hash:08x}; host and firmware were "
                f"built from different protocol definitions: flash matching firmware"
            )
        self.info = info
        return info

    def close(self) -> None:
        """Vents every valve (best effort), then closes the port."""
        if self._port is None:
            return
        try:
            self.set_valves(0)
        except DeviceError:
            pass  # the device may already be gone; it vents by itself via its deadman
        finally:
            self._port.close()
            self._port = None

    def __enter__(self) -> DeviceClient:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ commands

    def hello(self) -> P.HelloInfo:
        return self.request(P.Hello(), P.HelloInfo)

    def set_valves(self, mask: int) -> P.Ack:
        """Absolute valve state: bit i opens channel i. Returns the ack (mask as driven)."""
        if not 0 <= mask <= 0xFF:
            raise SettingError(f"valve mask {mask} is outside 0..0xFF")
        return self.request(P.SetValves(mask), P.Ack)

    def status(self) -> P.StatusInfo:
        return self.request(P.Status(), P.StatusInfo)

    def config(self, deadman_ms: int) -> P.Ack:
        if not P.DEADMAN_MIN_MS <= deadman_ms <= P.DEADMAN_MAX_MS:
            raise SettingError(
                f"deadman {deadman_ms} ms is outside {P.DEADMAN_MIN_MS}..{P.DEADMAN_MAX_MS} ms"
            )
        return self.request(P.Config(deadman_ms), P.Ack)

    def estop(self) -> P.Ack:
        return self.request(P.Estop(), P.Ack)

    def clear(self) -> P.Ack:
        return self.request(P.Clear(), P.Ack)

    def wdt_test(self) -> P.Ack:
        """Bench test: the device acks, vents and stalls until its hardware watchdog resets it."""
        return self.request(P.WdtTest(), P.Ack, retries=0, timeout=0.5)

    # ------------------------------------------------------------ transport

    def send_raw(self, data: bytes) -> None:
        """Writes bytes as they are (for tests of the device's input handling)."""
        with self._lock:
            self._write(data)

    def read_replies(self, count: int, quiet: float = 0.5) -> list[tuple[P.Frame, P.Message]]:
        """Reads replies, whatever their seq, until `count` (or more) arrived or none came for
        `quiet` seconds; returns (frame, message) pairs in arrival order (for tests of the device's
        output after send_raw). Bytes that are no valid message count in stats.bad_frames."""
        got: list[tuple[P.Frame, P.Message]] = []
        with self._lock:
            if self._port is None:
                raise DeviceError(f"{self.url} is not open; call connect() first")
            deadline = time.monotonic() + quiet
            while len(got) < count and time.monotonic() < deadline:
                replies = self._read_replies()
                if replies:
                    got += replies
                    deadline = time.monotonic() + quiet
        return got

    def request(
        self,
        msg: P.Message,
        expect: type[M],
        retries: int | None = None,
        timeout: float | None = None,
    ) -> M:
        """Sends msg and returns its reply of type expect; raises CommandRejected on ERROR,
        NoReplyError when no matching reply comes after 1 + retries transmissions, each
        awaited for timeout seconds (default: reply_timeout). An ERROR saying the frame lost
        bytes on the way (protocol.damaged_on_the_way) is answered like a lost reply: the
        same frame goes again, while retries last."""
        name = type(msg).__name__
        with self._lock:
            self._seq = (self._seq + 1) & 0xFF
            seq = self._seq
            wire = P.encode_message(msg, seq)
            tries = 1 + (self.retries if retries is None else retries)
            for attempt in range(tries):
                if attempt:
                    self.stats.retransmits += 1
                self._write(wire)
                self.stats.sent += 1
                wait = self.reply_timeout if timeout is None else timeout
                reply = self._await(seq, time.monotonic() + wait)
                if reply is None:
                    continue
                if isinstance(reply, P.Error):
                    if P.damaged_on_the_way(msg, reply) and attempt + 1 < tries:
                        self.stats.damaged += 1
                        continue
                    raise CommandRejected(name, reply, self.url)
                if not isinstance(reply, expect) or (
                    isinstance(reply, P.Ack) and reply.cmd != msg.TYPE
                ):
                    raise DeviceError(
                        f"{self.url}: {name} (seq {seq}) answered by {reply}, "
                        f"expected {expect.__name__}"
                    )
                return reply
        raise NoReplyError(f"{self.url}: no reply to {name} (seq {seq}) after {tries} tries")

    def _write(self, data: bytes) -> None:
        if self._port is None:
            raise DeviceError(f"{self.url} is not open; call connect() first")
        try:
            self._port.write(data)
            self._port.flush()
        except PORT_ERRORS as exc:
            raise DeviceError(f"{self.url}: write failed: {exc}") from None

    def _read_replies(self) -> list[tuple[P.Frame, P.Message]]:
        """The valid replies in what the port has now (waiting for at least one byte up to
        the port's timeout); bytes that are no valid message count in stats.bad_frames."""
        try:
            data = self._port.read(max(1, self._port.in_waiting))
        except PORT_ERRORS as exc:
            raise DeviceError(f"{self.url}: read failed: {exc}") from None
        replies = []
        for raw in self._splitter.feed(data):
            try:
                replies.append(P.decode_message(raw))
            except P.ProtocolError:
                self.stats.bad_frames += 1
        return replies

    def _await(self, seq: int, deadline: float) -> P.Message | None:
        """Reads until the reply with this seq arrives or the deadline passes."""
        while time.monotonic() < deadline:
            for frame, msg in self._read_replies():
                if frame.seq != seq:
                    self.stats.stale_replies += 1
                    continue
                return msg
        return None
