"""DeviceClient's link behaviour (retransmit, stale replies, handshake checks, venting on
close) against a scripted in-memory device; the real device is covered by tests/conformance."""

from __future__ import annotations

import pytest

from host import device as D
from host import protocol as P

HELLO = P.HelloInfo(fw_major=1, board=1, definition_hash=P.DEFINITION_HASH)


class FakeSerial:
    """Answers frames like the firmware would, with knobs to lose or precede replies."""

    def __init__(self, hello=HELLO):
        self.hello = hello
        self.rx = bytearray()
        self.splitter = P.FrameSplitter()
        self.received: list[tuple[int, P.Message]] = []
        self.drop_next = 0
        self.stale_before_next = False
        self.silent = False
        self.faults = 0
        self.cut_next = 0  # commands that arrive one byte short (answered bad_length)
        self.expects_length: int | None = None  # else the length bad_length says it expects

    # the slice of the pyserial API the client uses
    in_waiting = property(lambda self: len(self.rx))

    def write(self, data):
        for raw in self.splitter.feed(data):
            frame, msg = P.decode_message(raw)
            self.received.append((frame.seq, msg))
            if self.silent:
                continue
            if self.drop_next:
                self.drop_next -= 1
                continue
            if self.stale_before_next:
                self.stale_before_next = False
                self.rx += P.encode_message(P.Ack(cmd=msg.TYPE), (frame.seq - 1) & 0xFF)
            if self.cut_next and msg.LENGTH:
                self.cut_next -= 1  # as the firmware answers a frame that lost its last byte
                want = msg.LENGTH if self.expects_length is None else self.expects_length
                error = P.Error(cmd=msg.TYPE, code=P.E_BAD_LENGTH, detail=want)
                self.rx += P.encode_message(error, frame.seq)
                continue
            self.rx += P.encode_message(self.reply(msg), frame.seq)
        return len(data)

    def reply(self, msg):
        if isinstance(msg, P.Hello):
            return self.hello
        if isinstance(msg, P.SetValves):
            if self.faults and msg.mask:
                return P.Error(cmd=msg.TYPE, code=5, detail=self.faults)
            return P.Ack(cmd=msg.TYPE, mask=msg.mask)
        return P.Ack(cmd=msg.TYPE)

    def read(self, n):
        out, self.rx[:] = bytes(self.rx[:n]), self.rx[n:]
        return out

    def flush(self):
        pass

    def reset_input_buffer(self):
        self.rx.clear()

    def close(self):
        pass


@pytest.fixture
def fake(monkeypatch):
    dev = FakeSerial()
    monkeypatch.setattr(D.serial, "serial_for_url", lambda url, **kw: dev)
    return dev


def connected(fake, **kw):
    client = D.DeviceClient("fake://", reply_timeout=0.02, **kw)
    assert client.connect(attempts=2) == fake.hello
    return client


def test_lost_ack_is_retransmitted_with_the_same_seq(fake):
    c = connected(fake)
    fake.drop_next = 1
    assert c.set_valves(0x05).mask == 0x05
    sends = [(s, m) for s, m in fake.received if isinstance(m, P.SetValves)]
    assert len(sends) == 2 and sends[0] == sends[1]
    assert c.stats.retransmits == 1


def test_stale_reply_is_ignored(fake):
    c = connected(fake)
    fake.stale_before_next = True
    assert c.set_valves(0x07).mask == 0x07
    assert c.stats.stale_replies == 1
    assert c.stats.retransmits == 0


def test_frame_cut_on_the_way_is_sent_again(fake):
    c = connected(fake)
    fake.cut_next = 1
    assert c.set_valves(0x05).mask == 0x05
    sends = [(s, m) for s, m in fake.received if isinstance(m, P.SetValves)]
    assert len(sends) == 2 and sends[0] == sends[1]  # the same frame, the same seq
    assert (c.stats.retransmits, c.stats.damaged) == (1, 1)


def test_frame_cut_on_every_try_is_a_rejection(fake):
    c = connected(fake, retries=2)
    fake.cut_next = 3
    with pytest.raises(D.CommandRejected, match=r"Config: bad_length \(detail 2\)"):
        c.config(100)
    assert (c.stats.retransmits, c.stats.damaged) == (2, 2)


def test_bad_length_for_another_length_is_not_sent_again(fake):
    c = connected(fake)
    fake.cut_next, fake.expects_length = 1, 2  # a device built from other definitions
    with pytest.raises(D.CommandRejected, match=r"SetValves: bad_length \(detail 2\)"):
        c.set_valves(1)
    assert (c.stats.retransmits, c.stats.damaged) == (0, 0)


def test_silence_raises_after_every_retry(fake):
    c = connected(fake, retries=2)
    fake.silent = True
    with pytest.raises(D.NoReplyError, match=r"no reply to Status \(seq \d+\) after 3 tries"):
        c.status()


def test_definition_mismatch_is_refused(monkeypatch):
    dev = FakeSerial(hello=P.HelloInfo(definition_hash=0x12345678))
    monkeypatch.setattr(D.serial, "serial_for_url", lambda url, **kw: dev)
    with pytest.raises(D.HandshakeError, match="0x12345678 differs from this host's"):
        D.DeviceClient("fake://", reply_timeout=0.02).connect(attempts=1)


def test_protocol_mismatch_is_refused(monkeypatch):
    dev = FakeSerial(hello=P.HelloInfo(protocol=2, definition_hash=P.DEFINITION_HASH))
    monkeypatch.setattr(D.serial, "serial_for_url", lambda url, **kw: dev)
    with pytest.raises(D.HandshakeError, match="speaks protocol 2"):
        D.DeviceClient("fake://", reply_timeout=0.02).connect(attempts=1)


def test_rejection_names_the_latched_fault(fake):
    c = connected(fake)
    fake.faults = P.FAULT_ESTOP
    with pytest.raises(D.CommandRejected, match=r"SetValves: fault_latched \(latched: estop"):
        c.set_valves(1)


def test_close_vents_and_context_manager(fake):
    with D.DeviceClient("fake://", reply_timeout=0.02) as c:
        c.set_valves(0xFF)
    assert fake.received[-1][1] == P.SetValves(0)


def test_bad_arguments_are_refused_before_sending(fake):
    c = connected(fake)
    with pytest.raises(ValueError, match="outside 0..0xFF"):
        c.set_valves(256)
    with pytest.raises(ValueError, match="deadman 10 ms is outside 50..2000"):
        c.config(10)


def test_a_port_that_fails_to_drain_is_a_device_error(fake, monkeypatch):
    """pyserial drains a POSIX port with termios.tcdrain, whose I/O error (a pty whose other
    side closed) is no SerialException: it must still be a DeviceError, which the link
    takes for a lost port and reconnects on."""
    termios = pytest.importorskip("termios")
    c = connected(fake)

    def gone():
        raise termios.error(5, "Input/output error")

    monkeypatch.setattr(fake, "flush", gone)
    with pytest.raises(D.DeviceError, match="write failed"):
        c.set_valves(1)
