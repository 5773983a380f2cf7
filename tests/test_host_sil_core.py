"""The SIL emulator's state machine replays the firmware's golden sessions byte for byte."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from host import protocol as P
from host.sil_core import DeviceCore

VECTORS = json.loads(
    (Path(__file__).resolve().parents[1] / "firmware/protocol/vectors.json").read_text()
)


@pytest.mark.parametrize("session", VECTORS["sessions"], ids=lambda s: s["name"])
def test_golden_session(session: dict) -> None:
    core = DeviceCore(reset_cause=session["reset_cause"])
    assert core.mcusr == session["mcusr"]
    for i, step in enumerate(session["steps"]):
        reply = b""
        if "send" in step:
            for b in bytes.fromhex(step["send"]):
                reply += core.rx_byte(b, step["t_ms"])
        else:
            core.tick(step["t_ms"])
        assert reply.hex() == (step.get("reply") or ""), f"step {i}"
        assert core.mask == step.get("mask", core.mask), f"step {i}"
        assert core.faults == step.get("faults", core.faults), f"step {i}"


@pytest.mark.parametrize("vec", VECTORS["broken"], ids=lambda v: v["name"])
def test_broken_frames_counted_without_valve_change(vec: dict) -> None:
    core = DeviceCore()
    for b in P.encode_message(P.SetValves(0x0F), 1):
        core.rx_byte(b, 0)
    assert core.mask == 0x0F
    out = b"".join(core.rx_byte(b, 1) for b in bytes.fromhex(vec["wire"]))
    assert out == b""
    assert core.mask == 0x0F
    assert core.crc_errors == (vec["error"] == "crc")
    assert core.framing_errors == (vec["error"] == "framing")


def test_deadman_deadline_matches_tick() -> None:
    core = DeviceCore()
    for b in P.encode_message(P.SetValves(1), 1):
        core.rx_byte(b, 100)
    deadline = core.deadline_ms()
    assert deadline == 100 + P.DEADMAN_DEFAULT_MS + 1
    assert not core.tick(deadline - 1)
    assert core.tick(deadline)
    assert core.mask == 0 and core.faults == P.FAULT_DEADMAN
    assert core.deadline_ms() is None
