"""The valve board's protocol state machine in Python, mirroring firmware/core/device.c.

Same dispatch order, error codes and details, counters, deadman rule (trips when more than
`deadman_ms` passed since the last accepted command, armed by any accepted command while no
fault is latched) and fault latch (any fault vents every valve; SET_VALVES with a non-zero mask
is refused until CLEAR). Time comes in as milliseconds, as in the firmware, so the SIL emulator
and the tests drive it with any clock. Framing and CRC come from `host.protocol`.
"""

from __future__ import annotations

import struct

from host import protocol as p

BOARD_UNO = 1  # HELLO board id of the firmware; the SIL emulator reports the same by default
FW_MAJOR, FW_MINOR = 1, 0
RESET_POWER_ON, RESET_EXTERNAL, RESET_BROWN_OUT, RESET_WATCHDOG = 1, 2, 3, 4
MCUSR_FOR_CAUSE = {RESET_POWER_ON: 0x01, RESET_EXTERNAL: 0x02, RESET_BROWN_OUT: 0x04,
                   RESET_WATCHDOG: 0x08}  # fmt: skip
_PAYLOAD_LEN = {
    p.SetValves.TYPE: 1,
    p.Config.TYPE: 2,
    p.WdtTest.TYPE: 2,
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

    def note_overrun(self, n: int) -> None:
        """Count n bytes lost before the parser saw them."""
        self.overruns += n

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
            return self._error(f, 1, p.PROTOCOL_VERSION)
        if f.type == 0 or f.type > p.WdtTest.TYPE:
            return self._error(f, 2, 0)
        want = _PAYLOAD_LEN.get(f.type, 0)
        if len(f.payload) != want:
            return self._error(f, 3, want)

        if f.type == p.SetValves.TYPE:
            m = f.payload[0]
            if self.channels < 8 and m >> self.channels:
                return self._error(f, 4, self.channels)
            if self.faults and m:
                return self._error(f, 5, self.faults)
            self.mask = m
        elif f.type == p.Config.TYPE:
            (ms,) = struct.unpack("<H", f.payload)
            if not p.DEADMAN_MIN_MS <= ms <= p.DEADMAN_MAX_MS:
                return self._error(f, 4, 0)
            self.deadman_ms = ms
        elif f.type == p.WdtTest.TYPE:
            if struct.unpack("<H", f.payload)[0] != p.WDT_TEST_MAGIC:
                return self._error(f, 6, 0)
            self.mask = 0
            self.stall_requested = True
        elif f.type == p.Estop.TYPE:
            self._vent_and_latch(p.FAULT_ESTOP)
        elif f.type == p.Clear.TYPE:
            self.faults = 0
            self.mask = 0

        self.last_valid_ms = now_ms
        self.deadman_armed = self.faults == 0

        if f.type == p.Hello.TYPE:
            msg: p.Message = p.HelloInfo(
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
        elif f.type == p.Status.TYPE:
            u16 = 0xFFFF
            msg = p.StatusInfo(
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
            msg = p.Ack(cmd=f.type, mask=self.mask, faults=self.faults)
        return p.encode_message(msg, f.seq)
