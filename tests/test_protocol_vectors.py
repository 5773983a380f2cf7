"""host/protocol.py against the golden frames in firmware/protocol/vectors.json (also read by
the firmware's C tests), plus round-trip properties of COBS and frames."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from host import protocol as P

VECTORS = json.loads(
    (Path(__file__).resolve().parents[1] / "firmware/protocol/vectors.json").read_text()
)


def test_vector_file_header():
    assert VECTORS["format"] == "truss-protocol-vectors/1"
    assert VECTORS["protocol_version"] == P.PROTOCOL_VERSION
    assert VECTORS["max_wire"] == P.MAX_WIRE == 64


def test_definition_text_and_hash_match_firmware():
    assert P.definition_text() == VECTORS["definition_text"]
    assert f"0x{P.DEFINITION_HASH:08x}" == VECTORS["definition_hash"]
    header = (Path(__file__).resolve().parents[1] / "firmware/core/protocol.h").read_text()
    assert f"#define TP_DEFINITION_HASH 0x{P.DEFINITION_HASH:08X}u" in header


def test_fnv1a_reference_values():
    assert P.fnv1a32(b"") == 0x811C9DC5
    assert P.fnv1a32(b"a") == 0xE40C292C


@pytest.mark.parametrize("vec", VECTORS["crc"], ids=lambda v: v["name"])
def test_crc_vectors(vec):
    assert P.crc16(bytes.fromhex(vec["data"])) == int(vec["crc"], 16)


@pytest.mark.parametrize("vec", VECTORS["cobs"], ids=lambda v: v["name"])
def test_cobs_vectors(vec):
    decoded, encoded = bytes.fromhex(vec["decoded"]), bytes.fromhex(vec["encoded"])
    assert P.cobs_encode(decoded) == encoded
    assert P.cobs_decode(encoded) == decoded


@pytest.mark.parametrize("vec", VECTORS["frames"], ids=lambda v: v["name"])
def test_frame_vectors_both_ways(vec):
    cls = P.BY_TYPE[vec["type"]]
    assert cls.__name__ == vec["message"]
    assert cls.DIRECTION == vec["direction"]
    msg = cls(**vec["fields"])
    wire = bytes.fromhex(vec["wire"])
    assert msg.pack().hex() == vec["payload"]
    assert P.encode_message(msg, vec["seq"]) == wire
    frame, decoded = P.decode_message(wire)
    assert (frame.seq, frame.type) == (vec["seq"], vec["type"])
    assert decoded == msg
    assert len(wire) <= P.MAX_WIRE


@pytest.mark.parametrize("vec", VECTORS["broken"], ids=lambda v: v["name"])
def test_broken_vectors_raise_the_right_error(vec):
    wire = bytes.fromhex(vec["wire"])
    err = P.CrcError if vec["error"] == "crc" else P.FramingError
    with pytest.raises(err):
        P.decode_frame(wire)


def test_sessions_messages_encode_to_their_bytes():
    n = 0
    for session in VECTORS["sessions"]:
        for step in session["steps"]:
            for key in ("send", "reply"):
                desc = step.get(f"{key}_message")
                if not desc or not step.get(key):
                    continue
                wire = bytes.fromhex(step[key])
                frame, msg = P.decode_message(wire)
                assert type(msg).__name__ == desc["message"]
                assert P.message_fields(msg) == desc["fields"]
                assert P.encode_message(msg, frame.seq) == wire
                n += 1
    assert n > 30


def test_cut_frames_pass_the_crc_and_their_error_says_resend():
    steps = [step for s in VECTORS["sessions"] for step in s["steps"] if "cut_from" in step]
    assert {step["cut_from"]["message"] for step in steps} == {"SetValves", "Config", "WdtTest"}
    for step in steps:
        original = getattr(P, step["cut_from"]["message"])(**step["cut_from"]["fields"])
        cut = P.decode_frame(bytes.fromhex(step["send"]))  # the CRC does not catch it
        assert cut.payload == original.pack()[:-1]
        whole = P.encode_message(original, cut.seq)
        assert bytes.fromhex(step["send"]) == whole[:-2] + whole[-1:]
        frame, error = P.decode_message(bytes.fromhex(step["reply"]))
        assert frame.seq == cut.seq
        assert P.damaged_on_the_way(original, error)
        assert not P.damaged_on_the_way(P.Status(), error)


def test_errors_name_what_and_where():
    with pytest.raises(P.FramingError, match="offset 2"):
        P.cobs_decode(bytes([0x03, 0x11, 0x00]))
    with pytest.raises(P.FramingError, match="runs 3 bytes past the end"):
        P.cobs_decode(bytes([0x05, 0x11]))
    with pytest.raises(P.CrcError, match="does not match"):
        P.decode_frame(bytes.fromhex(VECTORS["broken"][0]["wire"]))
    with pytest.raises(P.MessageError, match="unknown message type 0x09"):
        P.decode_message(P.encode_frame(P.Frame(seq=1, type=9)))
    with pytest.raises(P.MessageError, match="protocol version 2"):
        P.decode_message(P.encode_frame(P.Frame(seq=1, type=1, version=2)))
    with pytest.raises(P.MessageError, match="SetValves payload is 2 bytes, expected 1"):
        P.decode_message(P.encode_frame(P.Frame(seq=1, type=2, payload=b"\x01\x02")))
    with pytest.raises(P.MessageError, match="exceeds the 57-byte maximum"):
        P.encode_frame(P.Frame(seq=1, type=2, payload=bytes(58)))
    with pytest.raises(P.MessageError, match="SetValves: cannot pack"):
        P.SetValves(256).pack()


@given(st.binary(max_size=700))
def test_cobs_round_trip(data):
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + 1 + len(data) // 254
    assert P.cobs_decode(enc) == data


@given(
    st.integers(0, 255),
    st.integers(0, 255),
    st.binary(max_size=P.MAX_PAYLOAD),
)
def test_frame_round_trip(seq, type_, payload):
    frame = P.Frame(seq=seq, type=type_, payload=payload)
    wire = P.encode_frame(frame)
    assert wire.endswith(b"\x00") and 0 not in wire[:-1]
    assert len(wire) <= P.MAX_WIRE
    assert P.decode_frame(wire) == frame


@given(st.binary(min_size=1, max_size=P.MAX_PAYLOAD + 3), st.integers(0, 10_000))
def test_any_single_bit_flip_is_detected(payload, where):
    wire = P.encode_frame(P.Frame(seq=5, type=2, payload=payload[: P.MAX_PAYLOAD]))
    raw = bytearray(P.cobs_decode(wire[:-1]))
    bit = where % (len(raw) * 8)
    raw[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(P.CrcError):
        P.decode_frame(P.cobs_encode(bytes(raw)) + b"\x00")


@given(st.lists(st.binary(max_size=P.MAX_PAYLOAD), max_size=5), st.integers(1, 9))
def test_splitter_finds_every_frame_in_any_chunking(payloads, chunk):
    wires = [P.encode_frame(P.Frame(seq=i, type=3, payload=p)) for i, p in enumerate(payloads)]
    stream = b"\x00" + b"".join(wires)
    sp = P.FrameSplitter()
    got = []
    for i in range(0, len(stream), chunk):
        got += sp.feed(stream[i : i + chunk])
    assert [P.decode_frame(w).payload for w in got] == payloads


def test_splitter_drops_oversized_and_resyncs():
    sp = P.FrameSplitter()
    good = P.encode_message(P.Status(), 1)
    assert sp.feed(b"\x41" * 100 + b"\x00" + good) == [good]
    assert sp.oversized == 1
