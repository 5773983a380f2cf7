"""The valve board's protocol state machine in Python, mirroring firmware/core/device.c.

Same dispatch order, error codes and details, counters, deadman rule (trips when more than
`deadman_ms` passed since the last accepted command, armed by any accepted command while no
fault is latched) and fault latch (any fault vents every valve; SET_VALVES with a non-zero mask
is refused until CLEAR). Time comes in as milliseconds, as in the firmware, so the SIL emulator
and the tests drive it with any clock. Message types, payload lengths, fields, error codes and
constants come from `host.protocol` (built from host/protocol.json, as the firmware's header is),
framing and CRC too. A reply leaves at once: a pty has no baud rate, so the firmware's reply
queue never fills here.
"""

from __future__ import annotations

from host import protocol as p
from host.protocol import BOARD_UNO, RESET_BROWN_OUT, RESET_EXTERNAL, RESET_POWER_ON, RESET_WATCHDOG

__all__ = [
    "BOARD_UNO",
    "FW_MAJOR",
    "FW_MINOR",
    "MCUSR_FOR_CAUSE",
    "RESET_BROWN_OUT",
    "RESET_EXTERNAL",
    "RESET_POWER_ON",
    "RESET_WATCHDOG",
    "DeviceCore",
]

FW_MAJOR, FW_MINOR = 1, 0  # as firmware/core/version.h
MCUSR_FOR_CAUSE = {
    RESET_POWER_ON: 0x01,
    RESET_EXTERNAL: 0x02,
    RESET_BROWN_OUT: 0x04,
    RESET_WATCHDOG: 0x08,
}


class DeviceCore:
    """One board's protocol state: shadow valve mask, faults, counters, deadman."""

    def __init__(
        self,
        reset_cause: int = RESET_POWER_ON,
        channels: int = p.CHANNELS,
        board: int = BOARD_UNO,
    ) -> None:
        self.reset_cause = reset_cause
        self.mcusr = MCUSR_FOR_CAUSE.get(reset_cause, 0)
        self.channels = channels
        self.board = board
        self.mask = 0
        self.faults = p.FAULT_WATCHDOG if reset_cause == RESET_WATCHDOG else 0
        self.deadman_ms = p.DEADMAN_DEFAULT_MS
        self.deadman_armed = False
        self.last_valid_ms = 0
        self.stall_requested = False
        self.rx_frames = self.crc_errors = self.framing_errors = 0
        self.overruns = self.rejected = 0
        self._splitter = p.FrameSplitter()

    # ------------------------------------------------------------------ input
    def rx_byte(self, byte: int, now_ms: int) -> bytes:
        """Feed one received byte; returns the reply's wire bytes when it completed a frame
        that deserves one, else b""."""
        before = self._splitter.oversized
        frames = self._splitter.feed(bytes([byte]))
        if self._splitter.oversized != before:
            self.framing_errors += 1
        if not frames:
            return b""
        try:
            frame = p.decode_frame(frames[0])
        except p.CrcError:
            self.crc_errors += 1
            return b""
        except p.ProtocolError:
            self.framing_errors += 1
            return b""
        self.rx_frames += 1
        return self._dispatch(frame, now_ms)

    def tick(self, now_ms: int) -> bool:
        """Check the deadman; True when it just tripped (every valve vented, fault latched)."""
        if self.deadman_armed and (now_ms - self.last_valid_ms) % 2**32 > self.deadman_ms:
            self._vent_and_latch(p.FAULT_DEADMAN)
            return True
        return False

    def deadline_ms(self) -> int | None:
        """The first millisecond at which `tick` trips, or None when the deadman is disarmed."""
        return self.last_valid_ms + self.deadman_ms + 1 if self.deadman_armed else None

    # --------------------------------------------------------------- dispatch
    def _vent_and_latch(self, fault: int) -> None:
        self.mask = 0
        self.faults |= fault
        self.deadman_armed = False

    def _error(self, f: p.Frame, code: int, detail: int) -> bytes:
        self.rejected += 1
        return p.encode_message(p.Error(cmd=f.type, code=code, detail=detail), f.seq)

    def _dispatch(self, f: p.Frame, now_ms: int) -> bytes:
        if f.version != p.PROTOCOL_VERSION:
            return self._error(f, p.E_BAD_VERSION, p.PROTOCOL_VERSION)
        command = p.COMMANDS.get(f.type)
        if command is None:
            return self._error(f, p.E_UNKNOWN_TYPE, 0)
        if len(f.payload) != command.LENGTH:
            return self._error(f, p.E_BAD_LENGTH, command.LENGTH)
        msg = command.unpack(f.payload)

        if isinstance(msg, p.SetValves):
            if self.channels < 8 and msg.mask >> self.channels:
                return self._error(f, p.E_OUT_OF_RANGE, self.channels)
            if self.faults and msg.mask:
                return self._error(f, p.E_FAULT_LATCHED, self.faults)
            self.mask = msg.mask
        elif isinstance(msg, p.Config):
            if not p.DEADMAN_MIN_MS <= msg.deadman_ms <= p.DEADMAN_MAX_MS:
                return self._error(f, p.E_OUT_OF_RANGE, 0)
            self.deadman_ms = msg.deadman_ms
        elif isinstance(msg, p.WdtTest):
            if msg.magic != p.WDT_TEST_MAGIC:
                return self._error(f, p.E_BAD_MAGIC, 0)
            self.mask = 0
            self.stall_requested = True
        elif isinstance(msg, p.Estop):
            self._vent_and_latch(p.FAULT_ESTOP)
        elif isinstance(msg, p.Clear):
            self.faults = 0
            self.mask = 0

        self.last_valid_ms = now_ms
        self.deadman_armed = self.faults == 0

        reply: p.Message
        if isinstance(msg, p.Hello):
            reply = p.HelloInfo(
                protocol=p.PROTOCOL_VERSION,
                fw_major=FW_MAJOR,
                fw_minor=FW_MINOR,
                board=self.board,
                channels=self.channels,
                deadman_ms=self.deadman_ms,
                reset_cause=self.reset_cause,
                mcusr=self.mcusr,
                definition_hash=p.DEFINITION_HASH,
            )
        elif isinstance(msg, p.Status):
            u16 = 0xFFFF
            reply = p.StatusInfo(
                mask=self.mask,
                faults=self.faults,
                uptime_ms=now_ms % 2**32,
                deadman_ms=self.deadman_ms,
                rx_frames=self.rx_frames & u16,
                crc_errors=self.crc_errors & u16,
                framing_errors=self.framing_errors & u16,
                overruns=self.overruns & u16,
                rejected=self.rejected & u16,
            )
        else:
            reply = p.Ack(cmd=f.type, mask=self.mask, faults=self.faults)
        return p.encode_message(reply, f.seq)
