"""Codec of the truss valve-board protocol (spec: firmware/PROTOCOL.md). Pure, no I/O.

A frame is ``version, seq, type, payload, CRC-16/CCITT-FALSE (big-endian)``, COBS-encoded
and closed by one 0x00 byte. Every message, error code, fault bit and shared constant is
declared once, in ``host/protocol.json``: this module builds its message classes from that
file, and firmware/protocol/gen_header.py writes the firmware's C header from the same file.
The canonical text of the message declarations is hashed (FNV-1a 32) and the firmware reports
the same hash in HELLO, so a host and a device built from different definitions refuse to talk.
"""

from __future__ import annotations

import binascii
import json
import re
import struct
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

from sim.errors import TrussError

DESCRIPTION_PATH = Path(__file__).with_name("protocol.json")
DESCRIPTION_FORMAT = "truss-protocol-description/1"
HEADER_LEN = 3  # version, seq, type
CRC_LEN = 2
MIN_RAW = HEADER_LEN + CRC_LEN
DELIMITER = b"\x00"

# Payload field types: struct code and size in bytes (little-endian on the wire).
FIELD_TYPES = {"u8": ("B", 1), "u16": ("H", 2), "u32": ("I", 4)}


class DescriptionError(ValueError):
    """The protocol description (host/protocol.json) is malformed; the message says where."""


@dataclass(frozen=True)
class FieldSpec:
    """One payload field: name, type (u8/u16/u32), byte offset in the payload, default."""

    name: str
    type: str
    offset: int
    default: int = 0

    @property
    def size(self) -> int:
        return FIELD_TYPES[self.type][1]

    @property
    def code(self) -> str:
        return FIELD_TYPES[self.type][0]


@dataclass(frozen=True)
class MessageSpec:
    """One message as the description declares it, with its field offsets worked out."""

    name: str
    type: int
    direction: str  # "h2d" (host to device) or "d2h"
    fields: tuple[FieldSpec, ...]
    reply: str | None = None  # the reply's message name, for commands

    @property
    def length(self) -> int:
        """The payload length in bytes (every message has a fixed length)."""
        return sum(f.size for f in self.fields)

    @property
    def c_name(self) -> str:
        """The firmware's name: SetValves -> SET_VALVES."""
        return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", self.name).upper()


@dataclass(frozen=True)
class Description:
    """The whole protocol description: messages in wire-definition order, named numbers."""

    protocol_version: int
    max_wire: int
    messages: tuple[MessageSpec, ...]
    error_codes: dict[str, int]
    faults: dict[str, int]
    reset_causes: dict[str, int]
    boards: dict[str, int]
    constants: dict[str, int]
    source: str = "<description>"

    def message(self, name: str) -> MessageSpec:
        for m in self.messages:
            if m.name == name:
                return m
        raise DescriptionError(f"{self.source}: no message named {name!r}")

    def value(self, table: str, name: str) -> int:
        """A named number, e.g. value("error_codes", "bad_length"); a clear error if absent."""
        values = getattr(self, table)
        if name not in values:
            raise DescriptionError(f"{self.source}: {table} has no entry {name!r}")
        return values[name]


def _number(value: Any, where: str) -> int:
    """An int, or a string such as "0x1F" (JSON has no hexadecimal numbers)."""
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise DescriptionError(f"{where}: {value!r} is not a number")
    if isinstance(value, str):
        try:
            return int(value, 0)
        except ValueError:
            raise DescriptionError(f"{where}: {value!r} is not a number") from None
    return value


def _table(doc: dict, key: str, source: str, bits: bool = False) -> dict[str, int]:
    raw = doc.get(key)
    if not isinstance(raw, dict) or not raw:
        raise DescriptionError(f"{source}: {key!r} must be a non-empty object of name: number")
    out: dict[str, int] = {}
    for name, value in raw.items():
        v = _number(value, f"{source}: {key}.{name}")
        if not re.fullmatch(r"[a-z][a-z0-9_]*", name):
            raise DescriptionError(f"{source}: {key}.{name}: names are lower_snake_case")
        if not 0 <= v <= 0xFFFF or (bits and (v == 0 or v & (v - 1))):
            kind = "a single bit" if bits else "0..65535"
            raise DescriptionError(f"{source}: {key}.{name} = {v} is not {kind}")
        if v in out.values():
            raise DescriptionError(f"{source}: {key}.{name} = {v} is used twice")
        out[name] = v
    return out


def parse_description(doc: Any, source: str = "<description>") -> Description:
    """Checks a decoded description and works out offsets; DescriptionError names the fault."""
    if not isinstance(doc, dict) or doc.get("format") != DESCRIPTION_FORMAT:
        raise DescriptionError(f"{source}: not a {DESCRIPTION_FORMAT!r} document")
    version = _number(doc.get("protocol_version"), f"{source}: protocol_version")
    max_wire = _number(doc.get("max_wire"), f"{source}: max_wire")
    if not 1 <= version <= 255:
        raise DescriptionError(f"{source}: protocol_version {version} is outside 1..255")
    # COBS adds exactly one byte to a block of at most 254: the frame limits follow from that.
    if not MIN_RAW + 2 <= max_wire <= 256:
        raise DescriptionError(f"{source}: max_wire {max_wire} is outside {MIN_RAW + 2}..256")
    max_payload = max_wire - 2 - MIN_RAW
    constants = {
        name: _number(v, f"{source}: constants.{name}")
        for name, v in (doc.get("constants") or {}).items()
    }
    named = {"protocol_version": version, **constants}
    messages: list[MessageSpec] = []
    if not isinstance(doc.get("messages"), list) or not doc["messages"]:
        raise DescriptionError(f"{source}: 'messages' must be a non-empty list")
    for i, m in enumerate(doc["messages"]):
        where = f"{source}: messages[{i}]"
        if not isinstance(m, dict):
            raise DescriptionError(f"{where} is not an object")
        name = m.get("name")
        if not isinstance(name, str) or not re.fullmatch(r"[A-Z][A-Za-z0-9]*", name):
            raise DescriptionError(f"{where}: name {name!r} is not CamelCase")
        where = f"{source}: message {name}"
        type_ = _number(m.get("type"), f"{where}: type")
        direction = m.get("direction")
        if direction not in ("h2d", "d2h"):
            raise DescriptionError(f"{where}: direction {direction!r} is not 'h2d' or 'd2h'")
        lo, hi = (0x01, 0x7F) if direction == "h2d" else (0x80, 0xFF)
        if not lo <= type_ <= hi:
            raise DescriptionError(
                f"{where}: type 0x{type_:02X} of a {direction} message is outside "
                f"0x{lo:02X}..0x{hi:02X}"
            )
        if any(o.name == name or o.type == type_ for o in messages):
            raise DescriptionError(f"{where}: name or type 0x{type_:02X} is used twice")
        specs: list[FieldSpec] = []
        offset = 0
        for j, f in enumerate(m.get("fields", [])):
            fname, ftype = (f.get("name"), f.get("type")) if isinstance(f, dict) else (None, None)
            if not isinstance(fname, str) or not re.fullmatch(r"[a-z][a-z0-9_]*", fname):
                raise DescriptionError(f"{where}: field {j} has no lower_snake_case name")
            if ftype not in FIELD_TYPES:
                raise DescriptionError(
                    f"{where}.{fname}: type {ftype!r} is not one of {', '.join(FIELD_TYPES)}"
                )
            if any(s.name == fname for s in specs):
                raise DescriptionError(f"{where}.{fname}: field name used twice")
            default = f.get("default", 0)
            if isinstance(default, str) and default in named:
                default = named[default]
            default = _number(default, f"{where}.{fname}: default")
            specs.append(FieldSpec(fname, ftype, offset, default))
            offset += FIELD_TYPES[ftype][1]
        if offset > max_payload:
            raise DescriptionError(
                f"{where}: payload of {offset} bytes exceeds the {max_payload}-byte maximum"
            )
        reply = m.get("reply")
        if reply is not None and direction != "h2d":
            raise DescriptionError(f"{where}: only a command (h2d) has a reply")
        messages.append(MessageSpec(name, type_, direction, tuple(specs), reply))
    for m in messages:
        if m.reply is not None and not any(
            r.name == m.reply and r.direction == "d2h" for r in messages
        ):
            raise DescriptionError(
                f"{source}: message {m.name}: reply {m.reply!r} is no d2h message"
            )
    return Description(
        protocol_version=version,
        max_wire=max_wire,
        messages=tuple(messages),
        error_codes=_table(doc, "error_codes", source),
        faults=_table(doc, "faults", source, bits=True),
        reset_causes=_table(doc, "reset_causes", source),
        boards=_table(doc, "boards", source),
        constants=constants,
        source=source,
    )


def load_description(path: str | Path = DESCRIPTION_PATH) -> Description:
    """Reads and checks a protocol description file."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise DescriptionError(f"cannot read the protocol description {path}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise DescriptionError(f"{path}: not valid JSON: {exc}") from None
    return parse_description(doc, str(path))


DESCRIPTION = load_description()

PROTOCOL_VERSION = DESCRIPTION.protocol_version
MAX_WIRE = DESCRIPTION.max_wire  # with the delimiter: 64 bytes
MAX_ENCODED = MAX_WIRE - 1
MAX_RAW = MAX_ENCODED - 1
MAX_PAYLOAD = MAX_RAW - MIN_RAW

CHANNELS = DESCRIPTION.value("constants", "channels")
DEADMAN_DEFAULT_MS = DESCRIPTION.value("constants", "deadman_default_ms")
DEADMAN_MIN_MS = DESCRIPTION.value("constants", "deadman_min_ms")
DEADMAN_MAX_MS = DESCRIPTION.value("constants", "deadman_max_ms")
WDT_TEST_MAGIC = DESCRIPTION.value("constants", "wdt_test_magic")

FAULT_DEADMAN = DESCRIPTION.value("faults", "deadman")
FAULT_ESTOP = DESCRIPTION.value("faults", "estop")
FAULT_WATCHDOG = DESCRIPTION.value("faults", "watchdog")
FAULT_NAMES = {bit: name for name, bit in DESCRIPTION.faults.items()}

RESET_POWER_ON = DESCRIPTION.value("reset_causes", "power_on")
RESET_EXTERNAL = DESCRIPTION.value("reset_causes", "external")
RESET_BROWN_OUT = DESCRIPTION.value("reset_causes", "brown_out")
RESET_WATCHDOG = DESCRIPTION.value("reset_causes", "watchdog")
RESET_CAUSES = {code: name for name, code in DESCRIPTION.reset_causes.items()}

BOARD_UNO = DESCRIPTION.value("boards", "uno")

E_BAD_VERSION = DESCRIPTION.value("error_codes", "bad_version")
E_UNKNOWN_TYPE = DESCRIPTION.value("error_codes", "unknown_type")
E_BAD_LENGTH = DESCRIPTION.value("error_codes", "bad_length")
E_OUT_OF_RANGE = DESCRIPTION.value("error_codes", "out_of_range")
E_FAULT_LATCHED = DESCRIPTION.value("error_codes", "fault_latched")
E_BAD_MAGIC = DESCRIPTION.value("error_codes", "bad_magic")
ERROR_CODES = {code: name for name, code in DESCRIPTION.error_codes.items()}


class ProtocolError(TrussError):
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
    """Base of every message: TYPE is the wire type, LAYOUT the little-endian struct fields.

    The concrete classes below take TYPE, DIRECTION, LAYOUT, LENGTH and their fields (with
    defaults) from the description; a class only adds a docstring and convenience properties.
    """

    TYPE: ClassVar[int]
    DIRECTION: ClassVar[str]  # "h2d" (host to device) or "d2h"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = ()  # (struct code, field name)
    LENGTH: ClassVar[int] = 0  # payload bytes
    SPEC: ClassVar[MessageSpec]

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


def _declared(cls: type) -> type:
    """Makes cls the frozen dataclass of the description's message of the same name."""
    spec = DESCRIPTION.message(cls.__name__)
    cls.SPEC = spec
    cls.TYPE = spec.type
    cls.DIRECTION = spec.direction
    cls.LAYOUT = tuple((f.code, f.name) for f in spec.fields)
    cls.LENGTH = spec.length
    cls.__annotations__ = {f.name: int for f in spec.fields}
    for f in spec.fields:
        setattr(cls, f.name, f.default)
    return dataclass(frozen=True)(cls)


@_declared
class Hello(Message):
    """Handshake: answered by HelloInfo."""


@_declared
class SetValves(Message):
    """Absolute valve state: bit i opens channel i."""


@_declared
class Status(Message):
    """The cheap keep-alive: answered by StatusInfo."""


@_declared
class Config(Message):
    """Sets the deadman timeout."""


@_declared
class Estop(Message):
    """Vents every valve and latches the estop fault."""


@_declared
class Clear(Message):
    """Removes every latched fault; the valves stay vented."""


@_declared
class WdtTest(Message):
    """Bench test: the device acks, vents, then stalls until the hardware watchdog resets it."""


@_declared
class Ack(Message):
    """A command was accepted: its type, the valve mask as driven, the latched faults."""


@_declared
class HelloInfo(Message):
    """The device's identity, deadman timeout, reset cause and message-definition hash."""

    @property
    def reset_cause_name(self) -> str:
        return RESET_CAUSES.get(self.reset_cause, f"cause_{self.reset_cause}")


@_declared
class StatusInfo(Message):
    """Valve mask, faults, uptime, deadman timeout and the link counters."""


@_declared
class Error(Message):
    """A command was rejected: its type, the error code and a detail."""

    @property
    def code_name(self) -> str:
        return ERROR_CODES.get(self.code, f"code_{self.code}")


_CLASSES = {c.__name__: c for c in Message.__subclasses__()}  # the classes above
_missing = [m.name for m in DESCRIPTION.messages if m.name not in _CLASSES]
if _missing:
    raise DescriptionError(
        f"{DESCRIPTION.source} declares {', '.join(_missing)}, which host/protocol.py has no "
        "class for: add one (a docstring is enough)"
    )
MESSAGES: tuple[type[Message], ...] = tuple(_CLASSES[m.name] for m in DESCRIPTION.messages)
BY_TYPE: dict[int, type[Message]] = {m.TYPE: m for m in MESSAGES}
COMMANDS: dict[int, type[Message]] = {m.TYPE: m for m in MESSAGES if m.DIRECTION == "h2d"}


def definition_text(description: Description | None = None) -> str:
    """Canonical text of every message definition; the firmware's header holds the same."""
    d = DESCRIPTION if description is None else description
    lines = [f"truss-protocol/{d.protocol_version} max_wire={d.max_wire}"]
    for m in d.messages:
        layout = ",".join(f"{f.type}:{f.name}" for f in m.fields) or "-"
        lines.append(f"{m.name} 0x{m.type:02X} {m.direction} {layout}")
    return "\n".join(lines) + "\n"


def fnv1a32(data: bytes) -> int:
    """FNV-1a, 32-bit: the hash of the definition text."""
    h = 0x811C9DC5
    for b in data:
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    return h


def definition_hash(description: Description | None = None) -> int:
    """FNV-1a 32 of the definition text: HELLO reports it, the host checks it."""
    return fnv1a32(definition_text(description).encode("ascii"))


DEFINITION_HASH = definition_hash()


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


def damaged_on_the_way(msg: Message, error: Error) -> bool:
    """Whether `error` answers `msg` as a frame that lost bytes on the way: bad_length whose
    detail (the length the device expects) is the length msg was sent with. A frame that lost
    its last byte passes the CRC when that byte was 0x00 (see PROTOCOL.md); it changed
    nothing, and the host sends it again as after a lost reply."""
    return error.code == E_BAD_LENGTH and error.cmd == msg.TYPE and error.detail == len(msg.pack())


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
