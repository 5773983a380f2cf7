"""Writes the firmware's C header of the protocol from its description (host/protocol.json).

The header holds what the C side needs of the description: the protocol version and frame
limits, every message's type and payload length, each field's offset with a get and a put
accessor of the field's width, the payload length of each command type, the error codes,
fault bits, reset causes, board ids, shared constants, and the definition text and its hash.
The layout is worked out by host/protocol.py (the host's codec reads the same file), so the C
and Python sides cannot differ.

usage: gen_header.py [DESCRIPTION [OUT]]
    defaults: host/protocol.json and firmware/core/protocol.h. `make -C firmware generate`
    runs it; `make -C firmware test` checks the committed header is what it writes.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from host import protocol as P  # noqa: E402

USAGE = "usage: gen_header.py [DESCRIPTION [OUT]]"
DEFAULT_OUT = ROOT / "firmware" / "core" / "protocol.h"


def _u(value: int, hex_digits: int = 0) -> str:
    return f"0x{value:0{hex_digits}X}u" if hex_digits else f"{value}u"


def header(desc: P.Description) -> str:
    """The C header text for a checked description."""
    names: dict[str, str] = {}  # macro -> what defines it, to refuse a clash

    def define(name: str, value: str, comment: str = "") -> str:
        if name in names:
            raise P.DescriptionError(
                f"{desc.source}: C name {name} is made twice ({names[name]} and {comment or name})"
            )
        names[name] = comment or name
        return f"#define {name} {value}" + (f" /* {comment} */" if comment else "") + "\n"

    max_raw = desc.max_wire - 2
    out = [
        "/* Wire constants and message layouts of the truss valve-board protocol (prose:\n"
        " * firmware/PROTOCOL.md). Generated from host/protocol.json by\n"
        " * firmware/protocol/gen_header.py (make -C firmware generate); do not edit: make test\n"
        " * fails when this file differs from what the description gives. Portable C99. */\n",
        "#ifndef TP_PROTOCOL_H\n#define TP_PROTOCOL_H\n#include <stdint.h>\n\n",
        define("TP_PROTOCOL_VERSION", _u(desc.protocol_version)),
        "\n/* Frame sizes. raw = version, seq, type, payload, CRC (big-endian).\n"
        f" * On the wire: COBS(raw) then one 0x00 delimiter, at most {desc.max_wire} bytes in all."
        " */\n",
        define("TP_HEADER_LEN", _u(P.HEADER_LEN)),
        define("TP_CRC_LEN", _u(P.CRC_LEN)),
        define("TP_MIN_RAW", "(TP_HEADER_LEN + TP_CRC_LEN)"),
        define("TP_MAX_RAW", _u(max_raw)),
        define("TP_MAX_ENCODED", "(TP_MAX_RAW + 1u)", "COBS adds one byte per 254"),
        define("TP_MAX_WIRE", "(TP_MAX_ENCODED + 1u)", f"plus the delimiter: {desc.max_wire}"),
        define("TP_MAX_PAYLOAD", "(TP_MAX_RAW - TP_MIN_RAW)"),
        "\n/* Little-endian payload fields. */\n"
        "static inline uint8_t tp_get_u8(const uint8_t *p) { return p[0]; }\n"
        "static inline uint16_t tp_get_u16(const uint8_t *p)\n"
        "{\n    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));\n}\n"
        "static inline uint32_t tp_get_u32(const uint8_t *p)\n"
        "{\n    return (uint32_t)tp_get_u16(p) | ((uint32_t)tp_get_u16(p + 2) << 16);\n}\n"
        "static inline void tp_put_u8(uint8_t *p, uint8_t v) { p[0] = v; }\n"
        "static inline void tp_put_u16(uint8_t *p, uint16_t v)\n"
        "{\n    p[0] = (uint8_t)v;\n    p[1] = (uint8_t)(v >> 8);\n}\n"
        "static inline void tp_put_u32(uint8_t *p, uint32_t v)\n"
        "{\n    tp_put_u16(p, (uint16_t)v);\n    tp_put_u16(p + 2, (uint16_t)(v >> 16));\n}\n",
        "\n/* Messages: type, payload length, and per field its offset, TP_<MSG>_<FIELD>_GET(p) and\n"
        " * TP_<MSG>_<FIELD>_PUT(p, v), where p points at the payload. */\n",
    ]
    for m in desc.messages:
        size = f"{m.length} byte{'s' if m.length != 1 else ''}" if m.length else "no payload"
        reply = f", answered by {m.reply}" if m.reply else ""
        out.append(f"\n/* {m.name}, {m.direction}, {size}{reply} */\n")
        out.append(define(f"TP_{m.c_name}", _u(m.type, 2)))
        out.append(define(f"TP_{m.c_name}_LEN", _u(m.length)))
        for f in m.fields:
            base = f"TP_{m.c_name}_{f.name.upper()}"
            out.append(define(f"{base}_OFFSET", _u(f.offset), f.type))
            out.append(define(f"{base}_GET(p)", f"tp_get_{f.type}((p) + {base}_OFFSET)"))
            out.append(define(f"{base}_PUT(p, v)", f"tp_put_{f.type}((p) + {base}_OFFSET, (v))"))
    replies = [m for m in desc.messages if m.direction == "d2h"]
    longest = max(replies, key=lambda m: m.length)
    out.append("\n")
    out.append(define("TP_MAX_REPLY_LEN", _u(longest.length), f"the longest reply, {longest.name}"))
    out.append(
        "\n/* The payload length of command type t, or -1 when t is no command. */\n"
        "static inline int tp_command_len(uint8_t t)\n{\n    switch (t) {\n"
    )
    for m in desc.messages:
        if m.direction == "h2d":
            out.append(f"    case TP_{m.c_name}:\n        return TP_{m.c_name}_LEN;\n")
    out.append("    default:\n        return -1;\n    }\n}\n")

    tables = (
        ("ERROR codes.", "TP_E_", desc.error_codes, 0),
        ("Fault flags (latched until CLEAR).", "TP_FAULT_", desc.faults, 2),
        ("Reset causes reported by HELLO.", "TP_RESET_", desc.reset_causes, 0),
        ("Board ids reported by HELLO.", "TP_BOARD_", desc.boards, 0),
    )
    for title, prefix, values, digits in tables:
        out.append(f"\n/* {title} */\n")
        out += [define(f"{prefix}{n.upper()}", _u(v, digits)) for n, v in values.items()]
    out.append("\n/* Shared constants. */\n")
    for n, v in desc.constants.items():  # hexadecimal from 0x1000 up (magic numbers)
        out.append(define(f"TP_{n.upper()}", _u(v, 4) if v >= 0x1000 else _u(v)))

    text = P.definition_text(desc)
    lines = "".join(f'    "{line}\\n" \\\n' for line in text.splitlines())
    out.append(
        "\n/* Hash of the message definitions (FNV-1a 32 of TP_DEFINITION_TEXT), sent by HELLO so a"
        "\n * host built against other definitions refuses to talk. */\n"
    )
    out.append(define("TP_DEFINITION_HASH", _u(P.definition_hash(desc), 8)))
    out.append("#define TP_DEFINITION_TEXT \\\n" + lines.rstrip(" \\\n") + "\n")
    out.append("\n#endif\n")
    return "".join(out)


def write(description: Path, out: Path) -> None:
    """Writes the header for the description file to out (atomically)."""
    text = header(P.load_description(description))
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, out)


def main(argv: list[str]) -> int:
    if len(argv) > 2 or any(a.startswith("-") for a in argv):
        print(USAGE, file=sys.stderr)
        return 2
    description = Path(argv[0]) if argv else P.DESCRIPTION_PATH
    out = Path(argv[1]) if len(argv) > 1 else DEFAULT_OUT
    try:
        write(description, out)
    except P.DescriptionError as exc:
        print(f"gen_header.py: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
