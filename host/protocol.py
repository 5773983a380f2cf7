"""Codec of the truss valve-board protocol (spec: firmware/PROTOCOL.md). Pure, no I/O.

A frame is ``version, seq, type, payload, CRC-16/CCITT-FALSE (big-endian)``, COBS-encoded
and closed by one 0x00 byte. Every message is declared once in ``MESSAGES``; the canonical
text of those declarations is hashed (FNV-1a 32) and the firmware reports the same hash in
HELLO, so a host and a device built from different definitions refuse to talk.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, fields
from typing import ClassVar

PROTOCOL_VERSION = 1
HEADER_LEN = 3
CRC_LEN = 2
MIN_RAW = HEADER_LEN + CRC_LEN
MAX_RAW = 62
MAX_ENCODED = MAX_RAW + 1
MAX_WIRE = MAX_ENCODED + 1  # with the delimiter: 64 bytes
MAX_PAYLOAD = MAX_RAW - MIN_RAW
DELIMITER = b"\x00"

CHANNELS = 8
DEADMAN_DEFAULT_MS = 500
DEADMAN_MIN_MS = 50
DEADMAN_MAX_MS = 2000
WDT_TEST_MAGIC = 0xDEAD

FAULT_DEADMAN = 0x01
FAULT_ESTOP = 0x02
FAULT_WATCHDOG = 0x04
FAULT_NAMES = {FAULT_DEADMAN: "deadman", FAULT_ESTOP: "estop", FAULT_WATCHDOG: "watchdog"}

RESET_CAUSES = {0: "unknown", 1: "power_on", 2: "external", 3: "brown_out", 4: "watchdog"}

ERROR_CODES = {
    1: "bad_version",
    2: "unknown_type",
    3: "bad_length",
    4: "out_of_range",
    5: "fault_latched",
    6: "bad_magic",
}


class ProtocolError(Exception):
    """Bytes that are not a valid frame, or a frame that is not a valid message."""


class FramingError(ProtocolError):
    """Bad COBS, a frame too short or too long."""


class CrcError(ProtocolError):
    """The frame's CRC does not match its contents."""


class MessageError(ProtocolError):
    """A well-framed message with an unknown type, wrong length or bad field value."""


# ---------------------------------------------------------------- COBS and CRC


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (no delimiter added); the result contains no 0x00."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    # A full 254-byte block that ends the input needs no closing code byte.
    if not (data and data[-1] != 0 and not block):
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Decode one COBS block (no delimiter). Raises FramingError naming the bad offset."""
    if not data:
        raise FramingError("empty COBS block")
    out = bytearray()
    i = 0
    while i < len(data):
        code = data[i]
        if code == 0:
            raise FramingError(f"COBS block has a 0x00 at offset {i}")
        end = i + code
        if end > len(data):
            raise FramingError(
                f"COBS code 0x{code:02x} at offset {i} runs {end - len(data)} bytes past the end"
            )
        chunk = data[i + 1 : end]
        if 0 in chunk:
            raise FramingError(f"COBS block has a 0x00 at offset {i + 1 + chunk.index(0)}")
        out += chunk
        i = end
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); ``crc16(b"123456789") == 0x29B1``."""
    return binascii.crc_hqx(data, 0xFFFF)


# ---------------------------------------------------------------- frames


@dataclass(frozen=True)
class Frame:
    """One decoded frame: header fields and raw payload bytes."""

    seq: int
    type: int
    payload: bytes = b""
    version: int = PROTOCOL_VERSION


def encode_frame(frame: Frame) -> bytes:
    """Frame -> wire bytes (COBS + trailing 0x00)."""
    if not 0 <= frame.seq <= 255:
        raise MessageError(f"seq {frame.seq} is outside 0..255")
    if not 0 <= frame.type <= 255:
        raise MessageError(f"type {frame.type} is outside 0..255")
    if len(frame.payload) > MAX_PAYLOAD:
        raise MessageError(
            f"payload of {len(frame.payload)} bytes exceeds the {MAX_PAYLOAD}-byte maximum"
        )
    body = bytes([frame.version, frame.seq, frame.type]) + bytes(frame.payload)
    raw = body + crc16(body).to_bytes(2, "big")
    return cobs_encode(raw) + DELIMITER


def decode_frame(wire: bytes) -> Frame:
    """One frame's bytes (with or without its trailing 0x00) -> Frame, checking COBS and CRC."""
    block = wire[:-1] if wire.endswith(DELIMITER) else wire
    if 0 in block:
        raise FramingError(f"0x00 inside a frame at offset {block.index(0)}")
    if len(block) > MAX_ENCODED:
        raise FramingError(
            f"frame of {len(block)} encoded bytes exceeds the {MAX_ENCODED}-byte maximum"
        )
    raw = cobs_decode(block)
    if len(raw) < MIN_RAW:
        raise FramingError(f"frame of {len(raw)} bytes is shorter than header + CRC ({MIN_RAW})")
    body, got = raw[:-CRC_LEN], int.from_bytes(raw[-CRC_LEN:], "big")
    want = crc16(body)
    if got != want:
        raise CrcError(f"CRC 0x{got:04x} does not match the contents (0x{want:04x})")
    return Frame(version=body[0], seq=body[1], type=body[2], payload=bytes(body[HEADER_LEN:]))


class FrameSplitter:
    """Accumulates received bytes and yields complete frames' bytes, delimiter included.

    Oversized frames are dropped up to their delimiter, as the firmware does."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False
        self.oversized = 0

    def feed(self, data: bytes) -> list[bytes]:
        frames = []
        for b in data:
            if b == 0:
                if self._buf and not self._discarding:
                    frames.append(bytes(self._buf) + DELIMITER)
                self._buf.clear()
                self._discarding = False
            elif not self._discarding:
                if len(self._buf) >= MAX_ENCODED:
                    self._buf.clear()
                    self._discarding = True
                    self.oversized += 1
                else:
                    self._buf.append(b)
        return frames


# ---------------------------------------------------------------- messages


@dataclass(frozen=True)
class Message:
    """Base of every message: TYPE is the wire type, LAYOUT the little-endian struct fields."""

    TYPE: ClassVar[int]
    DIRECTION: ClassVar[str]  # "h2d" (host to device) or "d2h"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = ()  # (struct code, field name)

    def pack(self) -> bytes:
        fmt = "<" + "".join(code for code, _ in self.LAYOUT)
        values = [getattr(self, name) for _, name in self.LAYOUT]
        try:
            return struct.pack(fmt, *values)
        except struct.error as exc:
            raise MessageError(f"{type(self).__name__}: cannot pack {values}: {exc}") from None

    @classmethod
    def unpack(cls, payload: bytes) -> Message:
        fmt = "<" + "".join(code for code, _ in cls.LAYOUT)
        size = struct.calcsize(fmt)
        if len(payload) != size:
            raise MessageError(f"{cls.__name__} payload is {len(payload)} bytes, expected {size}")
        return cls(*struct.unpack(fmt, payload))


@dataclass(frozen=True)
class Hello(Message):
    TYPE: ClassVar[int] = 0x01
    DIRECTION: ClassVar[str] = "h2d"


@dataclass(frozen=True)
class SetValves(Message):
    TYPE: ClassVar[int] = 0x02
    DIRECTION: ClassVar[str] = "h2d"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("B", "mask"),)
    mask: int = 0


@dataclass(frozen=True)
class Status(Message):
    TYPE: ClassVar[int] = 0x03
    DIRECTION: ClassVar[str] = "h2d"


@dataclass(frozen=True)
class Config(Message):
    TYPE: ClassVar[int] = 0x04
    DIRECTION: ClassVar[str] = "h2d"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("H", "deadman_ms"),)
    deadman_ms: int = DEADMAN_DEFAULT_MS


@dataclass(frozen=True)
class Estop(Message):
    TYPE: ClassVar[int] = 0x05
    DIRECTION: ClassVar[str] = "h2d"


@dataclass(frozen=True)
class Clear(Message):
    TYPE: ClassVar[int] = 0x06
    DIRECTION: ClassVar[str] = "h2d"


@dataclass(frozen=True)
class WdtTest(Message):
    """Bench test: the device acks, vents, then stalls until the hardware watchdog resets it."""

    TYPE: ClassVar[int] = 0x07
    DIRECTION: ClassVar[str] = "h2d"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("H", "magic"),)
    magic: int = WDT_TEST_MAGIC


@dataclass(frozen=True)
class Ack(Message):
    TYPE: ClassVar[int] = 0x80
    DIRECTION: ClassVar[str] = "d2h"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("B", "cmd"), ("B", "mask"), ("B", "faults"))
    cmd: int = 0
    mask: int = 0
    faults: int = 0


@dataclass(frozen=True)
class HelloInfo(Message):
    TYPE: ClassVar[int] = 0x81
    DIRECTION: ClassVar[str] = "d2h"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (
        ("B", "protocol"),
        ("B", "fw_major"),
        ("B", "fw_minor"),
        ("B", "board"),
        ("B", "channels"),
        ("H", "deadman_ms"),
        ("B", "reset_cause"),
        ("B", "mcusr"),
        ("I", "definition_hash"),
    )
    protocol: int = PROTOCOL_VERSION
    fw_major: int = 0
    fw_minor: int = 0
    board: int = 0
    channels: int = CHANNELS
    deadman_ms: int = DEADMAN_DEFAULT_MS
    reset_cause: int = 0
    mcusr: int = 0
    definition_hash: int = 0

    @property
    def reset_cause_name(self) -> str:
        return RESET_CAUSES.get(self.reset_cause, f"cause_{self.reset_cause}")


@dataclass(frozen=True)
class StatusInfo(Message):
    TYPE: ClassVar[int] = 0x83
    DIRECTION: ClassVar[str] = "d2h"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (
        ("B", "mask"),
        ("B", "faults"),
        ("I", "uptime_ms"),
        ("H", "deadman_ms"),
        ("H", "rx_frames"),
        ("H", "crc_errors"),
        ("H", "framing_errors"),
        ("H", "overruns"),
        ("H", "rejected"),
    )
    mask: int = 0
    faults: int = 0
    uptime_ms: int = 0
    deadman_ms: int = DEADMAN_DEFAULT_MS
    rx_frames: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    overruns: int = 0
    rejected: int = 0


@dataclass(frozen=True)
class Error(Message):
    TYPE: ClassVar[int] = 0xFF
    DIRECTION: ClassVar[str] = "d2h"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (
        ("B", "cmd"),
        ("B", "code"),
        ("B", "detail"),
    )
    cmd: int = 0
    code: int = 0
    detail: int = 0

    @property
    def code_name(self) -> str:
        return ERROR_CODES.get(self.code, f"code_{self.code}")


MESSAGES: tuple[type[Message], ...] = (
    Hello,
    SetValves,
    Status,
    Config,
    Estop,
    Clear,
    WdtTest,
    Ack,
    HelloInfo,
    StatusInfo,
    Error,
)
BY_TYPE: dict[int, type[Message]] = {m.TYPE: m for m in MESSAGES}

_STRUCT_NAMES = {"B": "u8", "H": "u16", "I": "u32"}


def definition_text() -> str:
    """Canonical text of every message definition; the firmware embeds the same string."""
    lines = [f"truss-protocol/{PROTOCOL_VERSION} max_wire={MAX_WIRE}"]
    for m in MESSAGES:
        layout = ",".join(f"{_STRUCT_NAMES[c]}:{n}" for c, n in m.LAYOUT) or "-"
        lines.append(f"{m.__name__} 0x{m.TYPE:02X} {m.DIRECTION} {layout}")
    return "\n".join(lines) + "\n"


def fnv1a32(data: bytes) -> int:
    """FNV-1a, 32-bit: the hash of the definition text."""
    h = 0x811C9DC5
    for b in data:
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    return h


DEFINITION_HASH = fnv1a32(definition_text().encode("ascii"))


def encode_message(msg: Message, seq: int) -> bytes:
    """Message -> wire bytes."""
    return encode_frame(Frame(seq=seq, type=msg.TYPE, payload=msg.pack()))


def decode_message(wire: bytes) -> tuple[Frame, Message]:
    """Wire bytes -> (frame, message); raises a ProtocolError subclass saying what is wrong."""
    frame = decode_frame(wire)
    if frame.version != PROTOCOL_VERSION:
        raise MessageError(
            f"frame has protocol version {frame.version}, this host speaks {PROTOCOL_VERSION}"
        )
    cls = BY_TYPE.get(frame.type)
    if cls is None:
        raise MessageError(f"unknown message type 0x{frame.type:02x} (seq {frame.seq})")
    return frame, cls.unpack(frame.payload)


def fault_names(faults: int) -> list[str]:
    """Fault bit field -> names, e.g. 0x03 -> ["deadman", "estop"]."""
    names = [name for bit, name in FAULT_NAMES.items() if faults & bit]
    unknown = faults & ~sum(FAULT_NAMES)
    if unknown:
        names.append(f"0x{unknown:02x}")
    return names


def message_fields(msg: Message) -> dict[str, int]:
    """The message's fields as a plain dict (for logging and vectors)."""
    return {f.name: getattr(msg, f.name) for f in fields(msg)}
