"""Writes firmware/protocol/vectors.json: golden frames read by the C tests and the Python tests.

The expected replies below are written out by hand from PROTOCOL.md, message by message; this
script only encodes them. Run it after changing the protocol and review the diff:

    .venv/bin/python firmware/protocol/make_vectors.py
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from host import protocol as P  # noqa: E402

OUT = Path(__file__).with_name("vectors.json")

# COBS examples as published with the algorithm (Cheshire & Baker); encodings are literal.
COBS = [
    ("empty", "", "01"),
    ("one_zero", "00", "0101"),
    ("two_zeros", "0000", "010101"),
    ("zero_inside", "001100", "01021101"),
    ("mixed", "11220033", "0311220233"),
    ("no_zero", "11223344", "0511223344"),
    ("trailing_zeros", "11000000", "0211010101"),
    ("full_block", bytes(range(1, 255)).hex(), "ff" + bytes(range(1, 255)).hex()),
    ("zero_then_253", "00" + bytes(range(1, 255)).hex(), "01ff" + bytes(range(1, 255)).hex()),
    ("block_and_one", bytes(range(1, 256)).hex(), "ff" + bytes(range(1, 255)).hex() + "02ff"),
]

# CRC-16/CCITT-FALSE check value from the CRC catalogue, plus edge cases.
CRC = [("check", b"123456789".hex(), 0x29B1), ("empty", "", 0xFFFF), ("zero", "00", 0xE1F0)]

HASH = P.DEFINITION_HASH
HELLO_POWER_ON = P.HelloInfo(
    protocol=1,
    fw_major=1,
    fw_minor=0,
    board=1,
    channels=8,
    deadman_ms=500,
    reset_cause=1,
    mcusr=0x01,
    definition_hash=HASH,
)


def msg_entry(name: str, msg: P.Message, seq: int) -> dict:
    return {
        "name": name,
        "direction": msg.DIRECTION,
        "seq": seq,
        "message": type(msg).__name__,
        "type": msg.TYPE,
        "fields": P.message_fields(msg),
        "payload": msg.pack().hex(),
        "wire": P.encode_message(msg, seq).hex(),
    }


def raw_frame(version: int, seq: int, type_: int, payload: bytes) -> bytes:
    """A frame built field by field, for frames the typed API refuses to make."""
    return P.encode_frame(P.Frame(seq=seq, type=type_, payload=payload, version=version))


def with_crc(body: bytes, crc: int) -> bytes:
    return P.cobs_encode(body + crc.to_bytes(2, "big")) + b"\x00"


def broken_frames() -> list[dict]:
    good = P.encode_message(P.SetValves(0x0F), 7)
    body = bytes([1, 7, P.SetValves.TYPE, 0x0F])
    items = [
        ("crc_flipped", with_crc(body, P.crc16(body) ^ 0x0001), "crc", "last CRC bit flipped"),
        (
            "payload_flipped",
            with_crc(bytes([1, 7, 2, 0x0E]), P.crc16(body)),
            "crc",
            "payload 0x0F -> 0x0E, CRC of the original",
        ),
        (
            "crc_swapped",
            with_crc(body, int.from_bytes(P.crc16(body).to_bytes(2, "little"), "big")),
            "crc",
            "CRC sent little-endian",
        ),
        (
            "truncated_crc",
            P.cobs_encode(body + P.crc16(body).to_bytes(2, "big")[:1]) + b"\x00",
            "crc",
            "last CRC byte missing",
        ),
        (
            "truncated_short",
            P.cobs_encode(bytes([1, 7, 2, 0x0F])[:3]) + b"\x00",
            "framing",
            "3 bytes: shorter than header + CRC",
        ),
        ("one_byte", bytes([0x01, 0x00]), "framing", "COBS of nothing"),
        (
            "cobs_overrun",
            bytes([0x09, 0x01, 0x07, 0x00]),
            "framing",
            "COBS code 0x09 runs past the end",
        ),
        (
            "cut_mid_frame",
            good[:3] + b"\x00",
            "framing",
            "frame cut after 3 encoded bytes, then the delimiter",
        ),
        (
            "oversized",
            bytes([0x41] * 80) + b"\x00",
            "framing",
            "80 encoded bytes: longer than the 63-byte maximum",
        ),
        (
            "oversized_valid_cobs",
            P.cobs_encode(bytes([1, 7, 2]) + bytes(60) + b"\x12\x34") + b"\x00",
            "framing",
            "65 raw bytes: over the 62-byte frame limit",
        ),
        ("garbage_text", b"hello world\r\n\x00", "framing", "ASCII from a terminal"),
    ]
    out = []
    for name, wire, error, why in items:
        try:
            P.decode_frame(wire)
            kind = "ok"
        except P.CrcError:
            kind = "crc"
        except P.FramingError:
            kind = "framing"
        assert kind == error, f"{name}: the Python decoder says {kind}, table says {error}"
        out.append({"name": name, "wire": wire.hex(), "error": error, "why": why})
    return out


def cut_last_byte(msg: P.Message, seq: int) -> bytes:
    """msg's frame without its last byte, for a frame whose CRC ends in 0x00: the rest passes
    the CRC as a frame one payload byte shorter."""
    wire = P.encode_message(msg, seq)
    cut = wire[:-2] + wire[-1:]
    assert P.decode_frame(cut).payload == msg.pack()[:-1], f"{msg} at seq {seq}: CRC not ..00"
    return cut


def crc_ends_in_zero(msg: P.Message, seq: int) -> bool:
    return P.crc16(bytes([P.PROTOCOL_VERSION, seq, msg.TYPE]) + msg.pack()) & 0xFF == 0


def step(
    t_ms,
    send=None,
    reply=None,
    *,
    seq=0,
    tick=False,
    mask=None,
    faults=None,
    stall=None,
    cut_from=None,
):
    s: dict = {"t_ms": t_ms}
    if cut_from is not None:
        send = cut_last_byte(cut_from, seq)
        s["cut_from"] = {"message": type(cut_from).__name__, "fields": P.message_fields(cut_from)}
    if isinstance(send, P.Message):
        s["send"] = P.encode_message(send, seq).hex()
        s["send_message"] = {"message": type(send).__name__, "fields": P.message_fields(send)}
    elif send is not None:
        s["send"] = send.hex()
    if send is not None:
        s["reply"] = P.encode_message(reply, seq).hex() if reply is not None else ""
        if reply is not None:
            s["reply_message"] = {
                "message": type(reply).__name__,
                "fields": P.message_fields(reply),
            }
    if tick:
        s["tick"] = True
    for key, val in (("mask", mask), ("faults", faults), ("stall", stall)):
        if val is not None:
            s[key] = val
    return s


def sessions() -> list[dict]:
    A, E = P.Ack, P.Error
    basic = [
        step(0, P.Hello(), HELLO_POWER_ON, seq=0, mask=0, faults=0),
        step(1, P.SetValves(0xA5), A(cmd=2, mask=0xA5, faults=0), seq=1, mask=0xA5),
        step(
            10,
            P.Status(),
            P.StatusInfo(mask=0xA5, faults=0, uptime_ms=10, deadman_ms=500, rx_frames=3),
            seq=2,
        ),
        step(11, P.Config(1000), A(cmd=4, mask=0xA5, faults=0), seq=3),
        step(12, P.SetValves(0xA5), A(cmd=2, mask=0xA5, faults=0), seq=4, mask=0xA5),
        step(13, P.Estop(), A(cmd=5, mask=0, faults=2), seq=5, mask=0, faults=2),
        step(14, P.SetValves(0x01), E(cmd=2, code=5, detail=2), seq=6, mask=0, faults=2),
        step(15, P.SetValves(0x00), A(cmd=2, mask=0, faults=2), seq=7, mask=0),
        step(16, P.Clear(), A(cmd=6, mask=0, faults=0), seq=8, faults=0),
        step(17, P.SetValves(0x03), A(cmd=2, mask=0x03, faults=0), seq=9, mask=0x03),
        step(
            18,
            P.Hello(),
            P.HelloInfo(**{**P.message_fields(HELLO_POWER_ON), "deadman_ms": 1000}),
            seq=10,
        ),
    ]
    errors = [
        step(0, P.SetValves(0x0F), A(cmd=2, mask=0x0F, faults=0), seq=1, mask=0x0F),
        step(1, raw_frame(2, 2, P.Hello.TYPE, b""), E(cmd=1, code=1, detail=1), seq=2),
        step(2, raw_frame(1, 3, 0x09, b""), E(cmd=9, code=2, detail=0), seq=3),
        step(3, raw_frame(1, 4, P.Ack.TYPE, b"\x02\x00\x00"), E(cmd=0x80, code=2, detail=0), seq=4),
        step(4, raw_frame(1, 5, P.SetValves.TYPE, b"\x01\x02"), E(cmd=2, code=3, detail=1), seq=5),
        step(5, raw_frame(1, 6, P.Hello.TYPE, b"\x00"), E(cmd=1, code=3, detail=0), seq=6),
        step(6, P.Config(10), E(cmd=4, code=4, detail=0), seq=7),
        step(7, P.Config(5000), E(cmd=4, code=4, detail=0), seq=8),
        step(8, P.WdtTest(0x1234), E(cmd=7, code=6, detail=0), seq=9, stall=0),
        step(9, P.Config(50), A(cmd=4, mask=0x0F, faults=0), seq=10),
        step(10, P.Config(2000), A(cmd=4, mask=0x0F, faults=0), seq=11, mask=0x0F),
        step(11, b"\x00\x00\x00"),  # idle delimiters: not an error
        step(
            12,
            P.Status(),
            P.StatusInfo(
                mask=0x0F, faults=0, uptime_ms=12, deadman_ms=2000, rx_frames=12, rejected=8
            ),
            seq=12,
        ),
    ]
    deadman = [
        step(100, P.SetValves(0x0F), A(cmd=2, mask=0x0F, faults=0), seq=1, mask=0x0F),
        step(600, tick=True, mask=0x0F, faults=0),
        step(601, tick=True, mask=0, faults=1),
        step(602, P.SetValves(0x01), E(cmd=2, code=5, detail=1), seq=2, mask=0, faults=1),
        step(5000, tick=True, mask=0, faults=1),
        step(5001, P.Clear(), A(cmd=6, mask=0, faults=0), seq=3, faults=0),
        step(
            5400,
            P.Status(),
            P.StatusInfo(mask=0, faults=0, uptime_ms=5400, deadman_ms=500, rx_frames=4, rejected=1),
            seq=4,
        ),
        step(5900, tick=True, faults=0),
        step(5901, tick=True, faults=1),
    ]
    unarmed = [
        step(0, tick=True),
        step(100000, tick=True, mask=0, faults=0),
    ]
    watchdog = [
        step(
            0,
            P.Hello(),
            P.HelloInfo(**{**P.message_fields(HELLO_POWER_ON), "reset_cause": 4, "mcusr": 0x08}),
            seq=0,
            faults=4,
        ),
        step(1, P.SetValves(0x01), E(cmd=2, code=5, detail=4), seq=1, mask=0),
        step(2, P.Clear(), A(cmd=6, mask=0, faults=0), seq=2, faults=0),
        step(3, P.SetValves(0x81), A(cmd=2, mask=0x81, faults=0), seq=3, mask=0x81),
        step(4, P.WdtTest(), A(cmd=7, mask=0, faults=0), seq=4, mask=0, stall=1),
    ]
    # Frames that lost their last byte, a CRC low byte of 0x00: answered bad_length with the
    # original seq and the length the host sent (so the host sends them again), nothing changes.
    mask = next(m for m in range(256) if crc_ends_in_zero(P.SetValves(m), 2))
    config = next(P.Config(ms) for ms in range(51, 2000) if crc_ends_in_zero(P.Config(ms), 4))
    wdt_seq = next(s for s in range(256) if crc_ends_in_zero(P.WdtTest(), s))
    cut = [
        step(0, P.SetValves(0x0F), A(cmd=2, mask=0x0F, faults=0), seq=1, mask=0x0F),
        step(1, None, E(cmd=2, code=3, detail=1), seq=2, mask=0x0F, cut_from=P.SetValves(mask)),
        step(2, P.SetValves(mask), A(cmd=2, mask=mask, faults=0), seq=2, mask=mask),
        step(3, None, E(cmd=4, code=3, detail=2), seq=4, cut_from=config),
        step(4, None, E(cmd=7, code=3, detail=2), seq=wdt_seq, cut_from=P.WdtTest(), stall=0),
        step(
            5,
            P.Status(),
            P.StatusInfo(mask=mask, uptime_ms=5, deadman_ms=500, rx_frames=6, rejected=3),
            seq=6,
            mask=mask,
            faults=0,
        ),
    ]
    power_on = {"reset_cause": 1, "mcusr": 0x01}
    return [
        {"name": "basic", **power_on, "steps": basic},
        {"name": "errors", **power_on, "steps": errors},
        {"name": "deadman", **power_on, "steps": deadman},
        {"name": "deadman_unarmed_at_boot", **power_on, "steps": unarmed},
        {"name": "after_watchdog_reset", "reset_cause": 4, "mcusr": 0x08, "steps": watchdog},
        {"name": "frames_that_lost_their_last_byte", **power_on, "steps": cut},
    ]


def frames() -> list[dict]:
    return [
        msg_entry("hello", P.Hello(), 0),
        msg_entry("set_valves_a5", P.SetValves(0xA5), 1),
        msg_entry("set_valves_zero", P.SetValves(0x00), 2),
        msg_entry("set_valves_all", P.SetValves(0xFF), 255),
        msg_entry("status", P.Status(), 3),
        msg_entry("config_1000", P.Config(1000), 4),
        msg_entry("config_256", P.Config(256), 5),
        msg_entry("estop", P.Estop(), 6),
        msg_entry("clear", P.Clear(), 7),
        msg_entry("wdt_test", P.WdtTest(), 8),
        msg_entry("ack_set_valves", P.Ack(cmd=2, mask=0xA5, faults=0), 1),
        msg_entry("ack_estop", P.Ack(cmd=5, mask=0, faults=2), 6),
        msg_entry("hello_info", HELLO_POWER_ON, 0),
        msg_entry(
            "status_info",
            P.StatusInfo(
                mask=0x0F,
                faults=1,
                uptime_ms=0x01020304,
                deadman_ms=500,
                rx_frames=258,
                crc_errors=3,
                framing_errors=4,
                overruns=5,
                rejected=6,
            ),
            3,
        ),
        msg_entry("error_fault_latched", P.Error(cmd=2, code=5, detail=1), 9),
    ]


def main() -> None:
    doc = {
        "format": "truss-protocol-vectors/1",
        "protocol_version": P.PROTOCOL_VERSION,
        "max_wire": P.MAX_WIRE,
        "definition_text": P.definition_text(),
        "definition_hash": f"0x{HASH:08x}",
        "cobs": [{"name": n, "decoded": d, "encoded": e} for n, d, e in COBS],
        "crc": [{"name": n, "data": d, "crc": f"0x{c:04x}"} for n, d, c in CRC],
        "frames": frames(),
        "broken": broken_frames(),
        "sessions": sessions(),
    }
    fd, tmp = tempfile.mkstemp(dir=OUT.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    os.replace(tmp, OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
