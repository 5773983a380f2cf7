"""Protocol conformance, written once against firmware/PROTOCOL.md and run against the target
chosen by ``--target`` (the firmware ELF in simavr by default; see conftest.py)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from host import protocol as P
from host.device import CommandRejected, HandshakeError

VECTORS = json.loads(
    (Path(__file__).resolve().parents[2] / "firmware/protocol/vectors.json").read_text()
)


def wait_mask(reports, mask: int, start: int = 0, timeout: float = 1.0):
    ev = reports.wait_for(lambda e: e.kind == "PINS" and e.mask == mask, timeout, start)
    assert ev is not None, f"pins never showed mask 0x{mask:02x}; reports: {reports.pins()}"
    return ev


def test_handshake(target):
    info = target.client.info
    assert info.protocol == P.PROTOCOL_VERSION
    assert info.definition_hash == P.DEFINITION_HASH
    assert info.channels == P.CHANNELS
    assert info.deadman_ms == P.DEADMAN_DEFAULT_MS
    assert info.board == 1
    again = target.client.hello()
    assert again == info
    if target.reports is not None:
        assert info.reset_cause_name == "power_on"


def test_handshake_refuses_definition_mismatch(target):
    other = target.new_client()
    other.expected_hash = P.DEFINITION_HASH ^ 1
    with pytest.raises(HandshakeError, match="message-definition hash"):
        other.connect(attempts=3)
    other._port.close()


def test_every_command_is_acknowledged(target):
    c = target.client
    ack = c.set_valves(0x5A)
    assert (ack.cmd, ack.mask, ack.faults) == (P.SetValves.TYPE, 0x5A, 0)
    st = c.status()
    assert (st.mask, st.faults, st.deadman_ms) == (0x5A, 0, 500)
    ack = c.config(1000)
    assert (ack.cmd, ack.mask) == (P.Config.TYPE, 0x5A)
    assert c.status().deadman_ms == 1000
    assert c.hello().deadman_ms == 1000
    ack = c.estop()
    assert (ack.cmd, ack.mask, ack.faults) == (P.Estop.TYPE, 0, P.FAULT_ESTOP)
    ack = c.clear()
    assert (ack.cmd, ack.mask, ack.faults) == (P.Clear.TYPE, 0, 0)
    later = c.status()
    assert later.uptime_ms >= st.uptime_ms
    assert later.rx_frames > st.rx_frames


def test_invalid_commands_get_error_codes(target):
    c = target.client
    c.set_valves(0x0F)
    with pytest.raises(CommandRejected, match="out_of_range"):
        c.request(P.Config(10), P.Ack)
    with pytest.raises(CommandRejected, match="out_of_range"):
        c.request(P.Config(5000), P.Ack)
    with pytest.raises(CommandRejected, match="bad_magic"):
        c.request(P.WdtTest(0x1234), P.Ack)
    with pytest.raises(CommandRejected, match="bad_length"):
        c.request(_TwoByteSetValves(1, 2), P.Ack)
    st = c.status()
    assert st.mask == 0x0F
    assert st.rejected == 4
    assert st.deadman_ms == 500


class _TwoByteSetValves(P.Message):
    """SET_VALVES with one byte too many, to provoke bad_length."""

    TYPE = P.SetValves.TYPE
    DIRECTION = "h2d"
    LAYOUT = (("B", "a"), ("B", "b"))

    def __init__(self, a: int, b: int):
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)


def test_pins_match_acknowledged_mask(target, reports):
    c = target.client
    for mask in [1 << i for i in range(8)] + [0xFF, 0x00, 0xA5, 0x5A, 0x00]:
        start = len(reports.snapshot())
        ack = c.set_valves(mask)
        assert ack.mask == mask
        if mask != reports.mask() or start == 0:
            wait_mask(reports, mask, start)
        time.sleep(0.02)
        assert reports.mask() == ack.mask == c.status().mask


def test_bad_frames_are_rejected_and_counted(target):
    c = target.client
    c.set_valves(0x0F)
    before = c.status()
    n_pins = len(target.reports.pins()) if target.reports else 0
    expect = {"crc": 0, "framing": 0}
    for vec in VECTORS["broken"]:
        c.send_raw(bytes.fromhex(vec["wire"]))
        expect[vec["error"]] += 1
    c.send_raw(bytes(range(1, 200)) * 3 + b"\x00")  # garbage, oversized
    expect["framing"] += 1
    after = c.status()
    assert after.mask == 0x0F
    assert after.faults == 0
    assert after.crc_errors - before.crc_errors == expect["crc"]
    assert after.framing_errors - before.framing_errors == expect["framing"]
    assert after.rx_frames - before.rx_frames == 1  # only the STATUS itself
    assert after.rejected == before.rejected
    if target.reports is not None:
        assert len(target.reports.pins()) == n_pins, "a broken frame moved a valve"
        assert target.reports.mask() == 0x0F


@pytest.mark.parametrize("deadman_ms", [500, 200])
def test_deadman_vents_within_timeout(target, deadman_ms):
    c = target.client
    if deadman_ms != 500:
        c.config(deadman_ms)
    c.set_valves(0xFF)
    t_sent = time.monotonic()
    time.sleep(deadman_ms / 1000 * 1.1 + 0.3)
    st = c.status()
    assert st.mask == 0
    assert st.faults & P.FAULT_DEADMAN
    if target.reports is not None:
        events = target.reports.snapshot()
        opened = next(i for i, e in enumerate(events) if e.kind == "PINS" and e.mask == 0xFF)
        vent = next(e for e in events[opened:] if e.kind == "PINS" and e.mask == 0)
        last_rx = max(e.t_us for e in events if e.kind == "RXEND" and e.t_us < vent.t_us)
        quiet_ms = (vent.t_us - last_rx) / 1000
        assert deadman_ms <= quiet_ms <= deadman_ms * 1.1, f"vented after {quiet_ms:.2f} ms"
    else:
        assert time.monotonic() - t_sent >= deadman_ms / 1000
    with pytest.raises(CommandRejected, match="fault_latched"):
        c.set_valves(0x01)
    assert c.clear().faults == 0
    assert c.set_valves(0x01).mask == 0x01


def test_deadman_is_fed_by_valid_commands(target):
    c = target.client
    c.set_valves(0x03)
    for _ in range(10):  # 1 s of keep-alive at 10 Hz, twice the timeout
        time.sleep(0.1)
        assert c.status().faults == 0
    assert c.status().mask == 0x03


def test_estop_latches_until_clear(target):
    c = target.client
    c.set_valves(0x33)
    ack = c.estop()
    assert ack.mask == 0 and ack.faults == P.FAULT_ESTOP
    if target.reports is not None:
        wait_mask(target.reports, 0)
    for mask in (0x01, 0xFF):
        with pytest.raises(CommandRejected, match="fault_latched.*estop"):
            c.set_valves(mask)
    time.sleep(0.6)  # longer than the deadman: the latch holds on its own
    st = c.status()
    assert st.mask == 0 and st.faults == P.FAULT_ESTOP
    assert c.estop().faults == P.FAULT_ESTOP  # idempotent
    ack = c.clear()
    assert ack.faults == 0 and ack.mask == 0
    assert c.set_valves(0x01).mask == 0x01
    if target.reports is not None:
        wait_mask(target.reports, 0x01)


def test_watchdog_reset_is_reported(target):
    c = target.client
    c.set_valves(0x0F)
    start = len(target.reports.snapshot()) if target.reports else 0
    ack = c.wdt_test()
    assert ack.mask == 0
    if target.reports is not None:
        reset = target.reports.wait_for(
            lambda e: e.kind == "RESET" and e.cause == "watchdog", 2.0, start
        )
        assert reset is not None, f"no watchdog RESET report: {target.reports.snapshot()}"
        vent = wait_mask(target.reports, 0, start)
        assert vent.t_us <= reset.t_us, "valves were not vented before the stall"
    else:
        time.sleep(1.0)
    info = c.connect()
    assert info.reset_cause_name == "watchdog"
    st = c.status()
    assert st.faults & P.FAULT_WATCHDOG
    assert st.mask == 0
    with pytest.raises(CommandRejected, match="fault_latched.*watchdog"):
        c.set_valves(0x01)
    c.clear()
    assert c.set_valves(0x01).mask == 0x01


def test_retransmitted_command_is_harmless(target):
    c = target.client
    wire = P.encode_message(P.SetValves(0x21), 77)
    c.send_raw(wire + wire + wire)  # three copies, as after lost acks
    time.sleep(0.05)
    assert c.status().mask == 0x21
    # the three acks for seq 77 arrive before the STATUS reply and are dropped as stale
    assert c.stats.stale_replies >= 3


def _burst(n: int, first_seq: int) -> tuple[bytes, list[tuple[int, type[P.Message]]]]:
    """n commands back to back: STATUS (the longest reply), every tenth a SET_VALVES."""
    wire, sent = b"", []
    for i in range(n):
        seq = (first_seq + i) & 0xFF
        msg = P.SetValves(0x0F if i % 20 == 9 else 0x3C) if i % 10 == 9 else P.Status()
        wire += P.encode_message(msg, seq)
        sent.append((seq, P.Ack if isinstance(msg, P.SetValves) else P.StatusInfo))
    return wire, sent


def test_burst_of_commands_gets_every_reply(target):
    c = target.client
    c.set_valves(0x0F)
    before = c.status()
    wire, sent = _burst(40, 100)
    c.send_raw(wire)  # written at once: the device reads them back to back
    replies = c.read_replies(len(sent), quiet=1.0)
    assert [(f.seq, type(m)) for f, m in replies] == sent
    counts = [m.rx_frames for _, m in replies if isinstance(m, P.StatusInfo)]
    assert counts == sorted(set(counts)), "each STATUS reports its own frame, in order"
    after = c.status()
    assert after.rx_frames - before.rx_frames == len(sent) + 1
    assert after.overruns == before.overruns
    assert after.mask == 0x3C


def test_longer_burst_loses_input_never_replies(target):
    """More than the device can hold: every frame it counts in rx_frames is answered, and
    the input it had no room for is counted in overruns."""
    c = target.client
    before = c.status()
    wire, sent = _burst(150, 0)
    c.send_raw(wire)
    replies = c.read_replies(len(sent), quiet=1.0)  # the deadman may trip meanwhile
    c.send_raw(P.DELIMITER)  # ends a frame whose tail was lost
    after = c.status()
    answered = (after.rx_frames - before.rx_frames - 1) & 0xFFFF
    assert len(replies) == answered
    seqs = [f.seq for f, _ in replies]
    assert seqs == [s for s, _ in sent if s in set(seqs)], "replies in the order of the burst"
    if answered < len(sent):
        assert after.overruns > before.overruns


def _cut_last_byte(wire: bytes) -> bytes:
    return wire[:-2] + wire[-1:]


def _crc_low_zero(seq: int, msg: P.Message) -> bool:
    return P.crc16(bytes([P.PROTOCOL_VERSION, seq, msg.TYPE]) + msg.pack()) & 0xFF == 0


def _set_valves_losing_crc_low_zero(seq: int) -> P.SetValves:
    """The SET_VALVES whose CRC ends in 0x00 at this seq: cut by one byte, it passes the CRC."""
    return next(P.SetValves(m) for m in range(256) if _crc_low_zero(seq, P.SetValves(m)))


CUT_CASES = {
    "set_valves": (1, _set_valves_losing_crc_low_zero(1)),
    "config": (5, next(P.Config(ms) for ms in range(51, 2000) if _crc_low_zero(5, P.Config(ms)))),
    "wdt_test": (next(s for s in range(256) if _crc_low_zero(s, P.WdtTest())), P.WdtTest()),
}


@pytest.mark.parametrize("case", CUT_CASES)
def test_frame_that_lost_its_last_byte_changes_nothing(target, case):
    seq, msg = CUT_CASES[case]
    c = target.client
    c.set_valves(0x0F)
    before = c.status()
    wire = P.encode_message(msg, seq)
    cut = _cut_last_byte(wire)
    assert P.decode_frame(cut).payload == msg.pack()[:-1], "passes the CRC as a shorter frame"
    c.send_raw(cut)
    replies = c.read_replies(1, quiet=0.5)
    # answered bad_length with the length the host sent: the host sends it again (PROTOCOL.md)
    error = P.Error(cmd=msg.TYPE, code=P.E_BAD_LENGTH, detail=len(msg.pack()))
    assert [(f.seq, m) for f, m in replies] == [(seq, error)]
    assert P.damaged_on_the_way(msg, error)
    after = c.status()
    assert (after.mask, after.faults, after.deadman_ms) == (0x0F, 0, before.deadman_ms)
    assert after.rejected == before.rejected + 1
    if not isinstance(msg, P.WdtTest):
        c.send_raw(wire)  # the same frame again, whole
        ack = c.read_replies(1, quiet=0.5)
        assert [(f.seq, type(m)) for f, m in ack] == [(seq, P.Ack)]
        assert ack[0][1].cmd == msg.TYPE


class _CutOnce:
    """A serial port that loses the last byte of the first SET_VALVES or CONFIG frame whose
    CRC ends in 0x00 (so that the rest passes the CRC), and notes every seq it sends."""

    def __init__(self, port):
        self._port = port
        self.cut = 0
        self.last_seq = 0

    def write(self, data):
        if len(data) > 1:
            frame = P.decode_frame(data)
            self.last_seq = frame.seq
            if (
                not self.cut
                and frame.type in (P.SetValves.TYPE, P.Config.TYPE)
                and P.crc16(P.cobs_decode(data[:-1])[:-2]) & 0xFF == 0
            ):
                self.cut += 1
                data = _cut_last_byte(data)
        return self._port.write(data)

    def __getattr__(self, name):
        return getattr(self._port, name)


def test_client_resends_a_frame_that_lost_its_last_byte(target, monkeypatch):
    import serial

    links = []
    open_port = serial.serial_for_url
    monkeypatch.setattr(
        serial,
        "serial_for_url",
        lambda url, **kw: links.append(_CutOnce(open_port(url, **kw))) or links[-1],
    )
    c = target.new_client()
    c.connect()
    link = links[0]
    mask = _set_valves_losing_crc_low_zero((link.last_seq + 1) & 0xFF).mask
    ack = c.set_valves(mask)
    assert link.cut == 1, "the test link cut no frame"
    assert (ack.mask, ack.faults) == (mask, 0)
    assert c.stats.damaged == 1 and c.stats.retransmits >= 1
    assert c.status().mask == mask
    c.close()
