"""`truss-host run` and `play` against the SIL emulator (and the firmware in simavr): a few
control steps, a faulty wire, a killed host, a pulled link, and the recording read back."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from host_helpers import (
    ELF,
    HARNESS,
    POLICY,
    ROOT,
    SMALL,
    dedup,
    host,
    is_subsequence,
    spawn_host,
    start_sil,
    step_masks,
    write_goal_policy,
    write_goal_wrapper,
)

from sim.rerun_truss import summarize_rrd

SPEED = "5"  # the plant then needs about a fifth of a core
# A faulty wire's per-byte loss and bit-flip rates. A HELLO exchange is 27 bytes: measured
# against the firmware in simavr, 55 % of tries succeed at these rates, so the handshake's 30
# attempts all fail with odds of about 1e-10. At 5 % / 1 % only 18 % did: a handshake then
# failed about once in 400 runs and a 41-try HELLO once in 3000 (one did, in CI).
FAULTY_WIRE = ("--drop", "0.02", "--corrupt", "0.005")
pytestmark = pytest.mark.timeout(180)


@pytest.fixture
def sil_factory(tmp_path):
    started = []

    def make(*args: str):
        sil = start_sil(*args, stderr_path=tmp_path / f"sil{len(started)}.stderr")
        started.append(sil)
        return sil

    yield make
    for sil in started:
        sil.stop()


def test_run_policy_against_sil_with_recording(sil_factory, tmp_path):
    sock = str(tmp_path / "plant.sock")
    sil = sil_factory(
        "--truss", str(SMALL), "--policy", str(POLICY), "--speed", SPEED, "--link", sock
    )
    rrd = tmp_path / "run.rrd"
    # No --speed: the loop takes the emulator's from its plant link.
    r = host(
        "run",
        "--port",
        sil.port,
        "--policy",
        str(POLICY),
        "--steps",
        "6",
        "--rrd",
        str(rrd),
        "--link",
        sock,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"run: forward policy, 6 steps of 1 s at {SPEED}x, observer twin")
    masks = step_masks(r.stdout)
    assert len(masks) == 6
    assert "step 6/6" in r.stdout and "loop" in r.stdout and "link ok rtt" in r.stdout
    assert "valves vented" in r.stdout
    # The pins followed the acknowledged masks in order and ended vented.
    assert sil.wait_pins(lambda p: p.mask == 0, 2.0, start=len(sil.pins()) - 1) is not None
    pins = dedup(sil.masks())
    assert pins[-1] == 0
    assert is_subsequence([m for m in pins if m], dedup(masks))
    summary = summarize_rrd(rrd)
    for entity in (
        "/twin/joints",
        "/twin/beams",
        "/plant/joints",
        "/valves/commanded",
        "/valves/acked",
        "/timing/loop_ms",
        "/timing/policy_ms",
        "/timing/twin_ms",
        "/timing/link_ms",
        "/link/rtt_ms",
        "/link/crc_errors",
    ):
        assert entity in summary, f"{entity} missing from {sorted(summary)}"
        assert {"step", "wall_time"} <= summary[entity]["timelines"]
    # One frame per step as its mask was applied, and the final pose.
    assert summary["/twin/joints"]["rows"] == 7
    assert summary["/plant/joints"]["rows"] == 7
    assert summary["/valves/acked"]["rows"] == 7
    assert "/events" in summary


def test_run_with_plant_observer_under_model_mismatch(sil_factory, tmp_path):
    sock = str(tmp_path / "plant.sock")
    sil = sil_factory(
        "--truss",
        str(SMALL),
        "--policy",
        str(POLICY),
        "--speed",
        SPEED,
        "--link",
        sock,
        "--friction-scale",
        "0.3",
        "--actuator-scale",
        "1.5",
    )
    r = host(
        "run",
        "--port",
        sil.port,
        "--policy",
        str(POLICY),
        "--steps",
        "5",
        "--speed",
        SPEED,
        "--observer",
        "plant",
        "--link",
        sock,
    )
    assert r.returncode == 0, r.stderr
    assert len(step_masks(r.stdout)) == 5
    found = re.findall(
        r"^(twin|plant): moved ([-+.\d]+) m forward, ([-+.\d]+) m left", r.stdout, re.M
    )
    moved = {who: (float(fwd), float(left)) for who, fwd, left in found}
    assert set(moved) == {"twin", "plant"}
    # The slippery, faster plant does not follow the nominal twin. (Travel is printed to 0.1 mm;
    # compared on the forward coordinate alone, at 1 mm, both once read -0.033 in a loaded CI run.)
    assert moved["twin"] != moved["plant"]


def test_run_at_real_time_keeps_the_deadman_fed(sil_factory):
    # The small policy's control period (1 s) is twice the deadman timeout: only the
    # keep-alive thread keeps the device from venting between steps.
    sil = sil_factory("--truss", str(SMALL), "--policy", str(POLICY))
    r = host("run", "--port", sil.port, "--policy", str(POLICY), "--steps", "3")
    assert r.returncode == 0, r.stderr
    assert "latched" not in r.stderr


def _small_design_files(tmp_path: Path) -> Path:
    """channels.json (the policy's map) and sequences.json side by side, as evolve writes
    them: `play` finds the truss from the name in channels.json (examples/small.json)."""
    from export.design_files import Sequence, save_channels, save_sequences
    from export.policy import load_policy
    from sim.truss import load_truss

    truss = load_truss(SMALL)
    cmap = load_policy(POLICY).channel_map
    save_channels(tmp_path / "channels.json", truss, cmap)
    pattern = np.array([[1, 0, 0], [1, 1, 0], [0, 1, 1]], dtype=bool)
    # turn_left stops mid-loop, as a searched turn stops at the row end it was scored at.
    seqs = {"forward": Sequence(pattern, 9.0, 3.0), "turn_left": Sequence(pattern, 15.0, 3.0)}
    save_sequences(tmp_path / "sequences.json", truss, cmap, seqs)
    return tmp_path / "sequences.json"


def test_play_sequence_against_sil(sil_factory, tmp_path):
    seq = _small_design_files(tmp_path)
    sil = sil_factory("--truss", str(SMALL), "--policy", str(POLICY), "--speed", "30")
    rrd = tmp_path / "play.rrd"
    r = host(
        "play",
        "--port",
        sil.port,
        "--sequences",
        str(seq),
        "--task",
        "forward",
        "--loops",
        "2",
        "--speed",
        "30",
        "--rrd",
        str(rrd),
    )
    assert r.returncode == 0, r.stderr
    assert step_masks(r.stdout) == [0b001, 0b011, 0b110] * 2
    sil.wait_pins(lambda p: p.mask == 0, 2.0, start=len(sil.pins()) - 1)
    assert dedup(sil.masks()) == [0b001, 0b011, 0b110, 0b001, 0b011, 0b110, 0]
    assert summarize_rrd(rrd)["/twin/joints"]["rows"] == 7
    # Without --loops a sequence plays its seconds row by row: 15 s of 3-s rows are 5 rows,
    # one loop and two rows, not two loops.
    turn = host("play", "--port", sil.port, "--sequences", str(seq), "--task", "turn_left")
    assert turn.returncode == 0, turn.stderr
    assert step_masks(turn.stdout) == [0b001, 0b011, 0b110, 0b001, 0b011]
    bad = host("play", "--port", sil.port, "--sequences", str(seq), "--task", "moonwalk")
    assert bad.returncode == 1
    assert bad.stderr.strip().splitlines()[-1].startswith("error: ")
    assert "no task 'moonwalk'" in bad.stderr


def test_faulty_wire_run_completes_and_no_corrupt_frame_moves_a_valve(sil_factory):
    sil = sil_factory(
        "--truss",
        str(SMALL),
        "--policy",
        str(POLICY),
        "--speed",
        SPEED,
        *FAULTY_WIRE,
        "--seed",
        "3",
    )
    r = host("run", "--port", sil.port, "--policy", str(POLICY), "--steps", "30", "--speed", SPEED)
    assert r.returncode == 0, r.stderr
    masks = step_masks(r.stdout)
    assert len(masks) == 30
    # Every valve change the device made is one the host commanded, in the order it did.
    pins = dedup(sil.masks())
    assert set(pins) <= set(masks) | {0}
    assert is_subsequence([m for m in pins if m], dedup(masks))
    # The faults really happened: the device counted damaged frames, the host retransmitted.
    last = next(x for x in r.stdout.splitlines() if x.startswith("device: "))
    counts = dict(zip(last.split()[1::2], last.split()[2::2], strict=False))
    damaged = int(counts["crc_errors"]) + int(counts["framing_errors"])
    assert damaged > 0, last
    step_lines = [x for x in r.stdout.splitlines() if x.startswith("step ")]
    assert "retx 0 " not in step_lines[-1]
    assert any("link noisy" in x for x in step_lines)


def test_delayed_bytes_only_slow_the_link(sil_factory):
    sil = sil_factory(
        "--truss",
        str(SMALL),
        "--policy",
        str(POLICY),
        "--speed",
        SPEED,
        "--delay",
        "0.02",
        "--delay-ms",
        "30",
    )
    r = host("run", "--port", sil.port, "--policy", str(POLICY), "--steps", "10", "--speed", SPEED)
    assert r.returncode == 0, r.stderr
    pins = dedup(sil.masks())
    assert is_subsequence([m for m in pins if m], dedup(step_masks(r.stdout)))


def test_a_device_gone_silent_ends_the_run_with_vented_valves(sil_factory):
    sil = sil_factory("--truss", str(SMALL), "--policy", str(POLICY), "--speed", SPEED)
    proc = spawn_host(
        "run", "--port", sil.port, "--policy", str(POLICY), "--steps", "100", "--speed", SPEED
    )
    try:
        assert sil.wait_pins(lambda p: p.mask != 0, 30.0) is not None
        sil.proc.send_signal(signal.SIGUSR2)  # its transmitter goes quiet
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    r = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "no reply" in last, r.stderr
    assert "could not confirm the valves vented" in r.stderr
    # It still hears: the host's last SET_VALVES 0 (or its deadman) vented it.
    assert sil.wait_pins(lambda p: p.mask == 0, 1.0, start=len(sil.pins()) - 1) is not None


def _wait_for_hold(sil, mask: int, timeout: float = 15.0):
    ev = sil.wait_pins(lambda p: p.mask == mask, timeout)
    assert ev is not None, f"the valves never showed 0x{mask:02x}: {sil.masks()}"
    return ev


@pytest.mark.parametrize("deadman_ms", [500, 200])
def test_sigkill_of_the_host_vents_within_the_deadman(sil_factory, deadman_ms):
    sil = sil_factory("--truss", str(SMALL))
    extra = [] if deadman_ms == 500 else ["--deadman", str(deadman_ms)]
    proc = spawn_host("valves", "--port", sil.port, "0x05", *extra)
    try:
        _wait_for_hold(sil, 0x05)
        time.sleep(0.3)
        n = len(sil.pins())
        proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        ev = sil.wait_pins(lambda p: p.mask == 0, 2.0, start=n)
    finally:
        proc.kill()
        proc.wait()
    assert ev is not None, "the device never vented after the host was killed"
    assert ev.seen - killed <= deadman_ms / 1000 * 1.1 + 0.1
    rxend = [r for r in sil.reports if r.kind == "RXEND" and r.t_us < ev.t_us]
    quiet_ms = (ev.t_us - rxend[-1].t_us) / 1000
    assert deadman_ms <= quiet_ms <= deadman_ms * 1.1, quiet_ms


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_to_the_host_vents_before_it_exits(sil_factory, sig):
    sil = sil_factory("--truss", str(SMALL))
    proc = spawn_host("valves", "--port", sil.port, "0x03")
    try:
        _wait_for_hold(sil, 0x03)
        n = len(sil.pins())
        proc.send_signal(sig)
        sent = time.monotonic()
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    ev = sil.wait_pins(lambda p: p.mask == 0, 1.0, start=n)
    assert ev is not None
    assert ev.seen - sent < 0.3, "vented by the deadman, not by the host"
    assert proc.returncode == {signal.SIGTERM: 143, signal.SIGINT: 130}[sig]
    want = "stopped by SIGTERM" if sig == signal.SIGTERM else "stopped by Ctrl-C"
    assert err.strip().splitlines()[-1] == want


def test_pulled_link_ends_with_a_clear_message_and_vented_valves(sil_factory):
    sil = sil_factory("--truss", str(SMALL), "--policy", str(POLICY), "--speed", SPEED)
    proc = spawn_host(
        "run",
        "--port",
        sil.port,
        "--policy",
        str(POLICY),
        "--steps",
        "200",
        "--speed",
        SPEED,
        "--reconnect",
        "1",
    )
    try:
        assert sil.wait_pins(lambda p: p.mask != 0, 20.0) is not None
        time.sleep(0.3)
        sil.stop(signal.SIGTERM)
        t = time.monotonic()
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 1
    assert time.monotonic() - t < 5.0
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: lost the device on "), err
    assert "could not reconnect within 1 s" in last
    assert "vents by itself" in last
    assert sil.masks()[-1] == 0, "the emulator did not vent when it stopped"


def test_port_that_comes_back_is_reconnected(sil_factory, tmp_path):
    # A udev-style symlink re-pointed to a new emulator stands for a board that re-enumerated.
    port = tmp_path / "ttyTRUSS"
    first = sil_factory("--truss", str(SMALL), "--policy", str(POLICY), "--speed", SPEED)
    port.symlink_to(first.port)
    proc = spawn_host(
        "run",
        "--port",
        str(port),
        "--policy",
        str(POLICY),
        "--steps",
        "25",
        "--speed",
        SPEED,
        "--reconnect",
        "10",
    )
    try:
        assert first.wait_pins(lambda p: p.mask != 0, 20.0) is not None
        first.stop(signal.SIGTERM)
        time.sleep(0.3)
        second = sil_factory("--truss", str(SMALL), "--policy", str(POLICY), "--speed", SPEED)
        port.unlink()
        port.symlink_to(second.port)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "link lost" in err and "reconnected" in err
    assert len(step_masks(out)) == 25
    assert first.masks()[-1] == 0
    assert any(second.masks()) and second.masks()[-1] == 0


def test_device_reset_mid_run_is_noticed(sil_factory):
    sil = sil_factory("--truss", str(SMALL), "--policy", str(POLICY))
    proc = spawn_host("run", "--port", sil.port, "--policy", str(POLICY), "--steps", "4")
    try:
        assert sil.wait_pins(lambda p: p.mask != 0, 30.0) is not None
        sil.proc.send_signal(signal.SIGUSR1)  # the reset button
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    r = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    assert r.returncode == 0, r.stderr
    assert "the device reset" in r.stderr
    assert any(x.startswith("RESET") and "external" in x for x in sil.lines)


def test_too_few_device_channels_is_refused(sil_factory):
    sil = sil_factory("--truss", str(SMALL), "--policy", str(POLICY), "--board-channels", "2")
    r = host("run", "--port", sil.port, "--policy", str(POLICY), "--steps", "1")
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1].startswith("error: ")
    assert "drives 2 valves, the truss needs 3 channels" in r.stderr


def test_info_valves_monitor(sil_factory):
    sil = sil_factory("--truss", str(SMALL))
    r = host("info", "--port", sil.port)
    assert r.returncode == 0, r.stderr
    assert "channels: 8" in r.stdout and "reset cause: power_on" in r.stdout
    r = host("valves", "--port", sil.port, "0b101", "--for", "0.3")
    assert r.returncode == 0, r.stderr
    assert "holding 0x05" in r.stdout and "vented" in r.stdout
    assert dedup(sil.masks())[-2:] == [0x05, 0]
    r = host("monitor", "--port", sil.port, "--count", "2", "--interval", "0.05")
    assert r.returncode == 0, r.stderr
    assert len([x for x in r.stdout.splitlines() if x.startswith("uptime")]) == 2
    r = host("valves", "--port", sil.port, "0x1ff")
    assert r.returncode == 1 and r.stderr.strip() == "error: valve mask 0x1ff is outside 0..0xFF"


def test_next_session_clears_a_deadman_latch_but_not_an_estop(sil_factory):
    from host.device import DeviceClient

    sil = sil_factory("--truss", str(SMALL))
    assert host("valves", "--port", sil.port, "0x01", "--for", "0.1").returncode == 0
    time.sleep(0.7)  # the deadman trips after the first session ended
    r = host("valves", "--port", sil.port, "0x02", "--for", "0.1")
    assert r.returncode == 0, r.stderr
    assert "cleared the latched deadman fault" in r.stderr
    with DeviceClient(sil.port) as c:
        c.estop()
    r = host("valves", "--port", sil.port, "0x04", "--for", "0.1")
    assert r.returncode == 1
    assert "estop latched" in r.stderr and "--clear" in r.stderr
    assert 0x04 not in sil.masks()
    r = host("valves", "--port", sil.port, "0x04", "--for", "0.1", "--clear")
    assert r.returncode == 0, r.stderr
    assert dedup(sil.masks())[-2:] == [0x04, 0]


def test_missing_port_is_one_error_line():
    r = host("info", "--port", "/dev/does-not-exist", "--reconnect", "0")
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot open /dev/does-not-exist")


FIRMWARE_BUILT = pytest.mark.skipif(
    not (HARNESS.exists() and ELF.exists()), reason="firmware harness not built (make firmware)"
)


def harness_keeps_time(sil) -> None:
    """Skip when simavr runs well below real time: on an overloaded machine it falls behind
    and then catches up in bursts of simulated time, which the firmware's deadman rightly
    takes for host silence; a test would then measure the machine, not the code."""
    from host.device import DeviceClient

    with DeviceClient(sil.port, retries=40) as c:  # enough for a faulty wire
        marks = []
        for _ in range(2):
            n = len([r for r in sil.reports if r.kind == "RXEND"])
            c.hello()
            deadline = time.monotonic() + 2.0
            while len([r for r in sil.reports if r.kind == "RXEND"]) <= n:
                assert time.monotonic() < deadline, "the harness reported no RXEND"
                time.sleep(0.005)
            marks.append((time.monotonic(), [r for r in sil.reports if r.kind == "RXEND"][-1]))
            time.sleep(0.4)
    (w0, r0), (w1, r1) = marks
    speed = (r1.t_us - r0.t_us) / 1e6 / (w1 - w0)
    if speed < 0.7:
        pytest.skip(f"simavr runs at {speed:.2f}x real time on this loaded machine")


def check_fil_run(sil, r: subprocess.CompletedProcess) -> None:
    """Assert the run succeeded, unless it ended on a deadman latch while simavr, starved by
    the machine, caught up a burst of simulated time: that is the deadman doing its job."""
    if r.returncode != 0 and "deadman" in r.stderr:
        reps = list(sil.reports)
        burst = max(
            ((b.t_us - a.t_us) / 1e6 - (b.seen - a.seen) for a, b in pairwise(reps)),
            default=0.0,
        )
        if burst > 0.3:
            pytest.skip(f"simavr caught up {burst:.2f} s of simulated time in a burst")
    assert r.returncode == 0, r.stderr


@FIRMWARE_BUILT
def test_run_and_play_against_the_firmware_in_the_loop(sil_factory, tmp_path):
    # simavr needs most of a core to keep real time: a slow plant leaves it that core. On a
    # loaded machine simavr still falls behind and, catching up, compresses wall time into
    # bursts of simulated time: a long deadman keeps such a burst from passing for silence.
    sil = sil_factory(
        "--truss", str(SMALL), "--policy", str(POLICY), "--speed", "2", "--firmware", str(ELF)
    )
    harness_keeps_time(sil)
    r = host(
        "run",
        "--port",
        sil.port,
        "--policy",
        str(POLICY),
        "--steps",
        "4",
        "--speed",
        "2",
        "--deadman",
        "2000",
    )
    check_fil_run(sil, r)
    masks = step_masks(r.stdout)
    assert sil.wait_pins(lambda p: p.mask == 0, 2.0, start=len(sil.pins()) - 1) is not None
    pins = dedup(sil.masks())
    assert is_subsequence([m for m in pins if m], dedup(masks))
    seq = _small_design_files(tmp_path)
    r = host(
        "play",
        "--port",
        sil.port,
        "--sequences",
        str(seq),
        "--task",
        "forward",
        "--loops",
        "1",
        "--speed",
        "2",
        "--deadman",
        "2000",
    )
    check_fil_run(sil, r)
    assert step_masks(r.stdout) == [0b001, 0b011, 0b110]


@FIRMWARE_BUILT
def test_firmware_in_the_loop_through_a_faulty_wire(sil_factory):
    sil = sil_factory(
        "--truss",
        str(SMALL),
        "--policy",
        str(POLICY),
        "--speed",
        "2",
        "--firmware",
        str(ELF),
        *FAULTY_WIRE,
    )
    harness_keeps_time(sil)
    r = host(
        "run",
        "--port",
        sil.port,
        "--policy",
        str(POLICY),
        "--steps",
        "8",
        "--speed",
        "2",
        "--deadman",
        "2000",
    )
    check_fil_run(sil, r)
    masks = step_masks(r.stdout)
    pins = dedup(sil.masks())
    assert set(pins) <= set(masks) | {0}


@FIRMWARE_BUILT
def test_conformance_suite_passes_with_the_firmware_in_the_loop():
    env = {**os.environ, "TRUSS_SIL_FIRMWARE": str(ELF)}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "tests/conformance",
            "--target",
            "sil",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=170,
    )
    assert r.returncode == 0, r.stdout[-3000:]
    assert " passed" in r.stdout and "skipped" not in r.stdout


def test_bad_files_are_one_error_line(tmp_path):
    r = host("run", "--port", "/dev/null", "--policy", str(tmp_path / "none.onnx"))
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "none.onnx" in lines[0]
    r = host("sil", "--truss", str(tmp_path / "none.json"))
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    r = host("sil")  # no truss, and no design or policy to find one from
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: give --truss"), r.stderr


def test_host_imports_without_torch_or_codesign():
    code = (
        "import sys\n"
        "sys.modules['torch'] = None\n"
        "sys.modules['codesign'] = None\n"
        "import host.cli, host.link, host.runner, host.twin, host.run_recording, host.sil, host.designs\n"
        "import export.policy, export.design_files\n"
        "host.cli.cli.main(['--help'], standalone_mode=False)\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'codesign', 'gymnasium')"
        " and sys.modules[m] is not None]\n"
        "assert not bad, bad\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "run" in r.stdout and "sil" in r.stdout


def test_an_exception_in_the_loop_vents_the_valves(sil_factory):
    from host.link import DeviceLink, vent_on_exit

    sil = sil_factory("--truss", str(SMALL))
    link = DeviceLink(sil.port)
    link.connect()
    link.start_keepalive()
    with pytest.raises(ZeroDivisionError), vent_on_exit(link):
        link.set_valves(0x07)
        assert sil.wait_pins(lambda p: p.mask == 0x07, 2.0) is not None
        n = len(sil.pins())
        _ = 1 / 0
    assert sil.wait_pins(lambda p: p.mask == 0, 0.3, start=n) is not None
    assert link._port is None


TABLE_FORWARD = os.environ.get("TRUSS_TABLE_FORWARD")


@pytest.mark.slow
@pytest.mark.skipif(
    not TABLE_FORWARD,
    reason="set TRUSS_TABLE_FORWARD to a table forward.onnx "
    "(truss-codesign train/export on a GA design of examples/table.json)",
)
def test_table_forward_policy_walks_the_emulated_table_forward(sil_factory, tmp_path):
    sock = str(tmp_path / "plant.sock")
    table = str(ROOT / "examples" / "table.json")
    sil = sil_factory("--truss", table, "--policy", TABLE_FORWARD, "--speed", "5", "--link", sock)
    rrd = tmp_path / "forward.rrd"
    r = host(
        "run",
        "--port",
        sil.port,
        "--policy",
        TABLE_FORWARD,
        "--speed",
        "5",
        "--link",
        sock,
        "--rrd",
        str(rrd),
    )
    assert r.returncode == 0, r.stderr
    moved = dict(re.findall(r"^(twin|plant): moved ([-+.\d]+) m forward", r.stdout, re.M))
    assert float(moved["twin"]) > 0.05 and float(moved["plant"]) > 0.05, r.stdout
    summary = summarize_rrd(rrd)
    assert summary["/plant/joints"]["rows"] == summary["/twin/joints"]["rows"] > 0


TABLE_POLICY = ROOT / "examples" / "table_policies" / "forward.onnx"


@pytest.mark.parametrize("with_link", [False, True], ids=["port alone", "with --link"])
def test_a_policy_of_another_truss_is_refused_before_any_valve_moves(
    sil_factory, tmp_path, with_link
):
    sock = str(tmp_path / "plant.sock")
    sil = sil_factory("--policy", str(POLICY), "--speed", SPEED, "--link", sock)  # truss found
    link = ["--link", sock] if with_link else []
    r = host("run", "--port", sil.port, "--policy", str(TABLE_POLICY), "--steps", "2", *link)
    assert r.returncode == 1, r.stdout
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "is for truss 'table'" in lines[0] and "simulates truss 'small'" in lines[0]
    assert sil.masks() == []  # refused before it took the device


def test_a_plant_link_of_another_emulator_is_refused(sil_factory, tmp_path):
    sock = str(tmp_path / "plant.sock")
    driven = sil_factory("--policy", str(POLICY), "--speed", SPEED)
    sil_factory("--policy", str(POLICY), "--speed", SPEED, "--link", sock)
    r = host("run", "--port", driven.port, "--policy", str(POLICY), "--steps", "1", "--link", sock)
    assert r.returncode == 1
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"error: {sock} is the plant link of the emulator on ") and (
        f"not of the one on {driven.port}" in line
    ), line


def test_an_emulator_of_another_channel_map_is_refused(sil_factory, tmp_path):
    sil = sil_factory("--truss", str(SMALL))  # round-robin channels, not the policy's
    r = host("run", "--port", sil.port, "--policy", str(POLICY), "--steps", "2")
    assert r.returncode == 1
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("error: ") and "channel map" in line, line
    seq = _small_design_files(tmp_path)
    r = host("play", "--port", sil.port, "--sequences", str(seq), "--task", "forward")
    assert r.returncode == 1
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("error: ") and "channel map" in line, line


def test_run_learns_the_emulators_speed_and_refuses_another(sil_factory, tmp_path):
    sil = sil_factory("--truss", str(SMALL), "--policy", str(POLICY), "--speed", SPEED)
    r = host("run", "--port", sil.port, "--policy", str(POLICY), "--steps", "2")  # no --link
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"run: forward policy, 2 steps of 1 s at {SPEED}x")
    r = host("run", "--port", sil.port, "--policy", str(POLICY), "--steps", "2", "--speed", "1")
    assert r.returncode == 1
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("error: --speed 1") and f"runs at {SPEED}x" in line, line
    seq = _small_design_files(tmp_path)
    r = host(
        "play", "--port", sil.port, "--sequences", str(seq), "--task", "forward", "--speed", "2"
    )
    assert r.returncode == 1 and f"runs at {SPEED}x" in r.stderr


def test_printed_travel_and_heading_are_the_tasks_measures(sil_factory, tmp_path):
    """`run` prints the twin's and the plant's travel as the forward and turn tasks measure
    the poses it recorded (sim.motion for both), not a centroid of its own."""
    from codesign.tasks import get_task
    from sim.engine import Trajectory
    from sim.rerun_truss import read_points
    from sim.truss import load_truss

    sock = str(tmp_path / "plant.sock")
    sil = sil_factory(
        "--truss", str(SMALL), "--policy", str(POLICY), "--speed", SPEED, "--link", sock
    )
    rrd = tmp_path / "run.rrd"
    r = host(
        "run",
        "--port",
        sil.port,
        "--policy",
        str(POLICY),
        "--steps",
        "6",
        "--link",
        sock,
        "--rrd",
        str(rrd),
    )
    assert r.returncode == 0, r.stderr
    printed = {
        who: (float(f), float(lft), float(h))
        for who, f, lft, h in re.findall(
            r"^(twin|plant): moved ([-+.\d]+) m forward, ([-+.\d]+) m left, turned ([-+.\d]+) deg",
            r.stdout,
            re.M,
        )
    }
    assert set(printed) == {"twin", "plant"}, r.stdout
    truss = load_truss(SMALL)
    for who in ("twin", "plant"):
        _, frames = read_points(rrd, f"{who}/joints", "step")
        traj = Trajectory(
            times=np.arange(len(frames), dtype=float),
            positions=frames[:, None],
            valves=np.zeros((len(frames), 1, 3), bool),
            z_min=frames[:, :, 2].min(axis=0)[None],
        )
        m = get_task("forward").measure(truss, traj)
        fwd, left, heading = printed[who]
        # Frames are float32. The plant's first recorded frame is read once the first mask
        # reached it, its printed travel counts from just before (on a loaded machine the
        # plant runs on meanwhile): the twin's frames are the printed ones exactly.
        tol = 2e-4 if who == "twin" else 5e-3
        assert fwd == pytest.approx(m["forward_m"][0], abs=tol), who
        assert left == pytest.approx(m["lateral_m"][0], abs=tol), who
        assert heading == pytest.approx(m["heading_deg"][0], abs=0.1 if who == "twin" else 2.0)
    assert printed["twin"][0] != 0.0


# Waypoints along the line the committed table forward policy walks. Measured on the emulator
# (the twin, 1 s steps; the plant within 4 cm): the body centre is 0.131 m forward after 2
# steps, 0.503 m after 12 (one gait cycle, with back-and-forth in between) and 0.716 m after
# 24, the end of its episode; it then holds still at 0.734 m. Each waypoint lies 0.25 m past
# the one before (beyond REACHED_M, 0.15 m: no two are reached at one pose), and each is
# within reach at the end of a gait cycle or before.
TABLE_WAYPOINTS = [[0.25, 0.0], [0.5, 0.0], [0.75, 0.0]]
GOAL_SPEED = "10"


def _tour(sil_factory, tmp_path: Path, policy: Path, waypoints, observer: str, *extra: str):
    """`truss-host run --goal-file` of `waypoints` with a goal `policy` on a fresh emulator at
    GOAL_SPEED, its plant linked, observed by `observer` (twin or plant); the finished run."""
    goals = tmp_path / "tour.json"
    goals.write_text(json.dumps({"format": "truss-goals/1", "waypoints": waypoints}))
    sock = str(tmp_path / "plant.sock")
    sil = sil_factory("--policy", str(policy), "--speed", GOAL_SPEED, "--link", sock)
    r = host(
        "run",
        "--port",
        sil.port,
        "--policy",
        str(policy),
        "--goal-file",
        str(goals),
        "--link",
        sock,
        "--observer",
        observer,
        *extra,
    )
    assert r.returncode == 0, r.stderr
    return r


def _strips(path: Path, entity: str) -> list[np.ndarray]:
    """The line strips logged at `entity`, in logging order: one (K, 3) array per row."""
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        if "LineStrips3D:strips" in rb.schema.names:
            rows = rb.column("LineStrips3D:strips").to_pylist()
            out += [np.asarray(r[0], dtype=np.float64) for r in rows if r]
    return out


@pytest.mark.slow
@pytest.mark.parametrize("observer", ["twin", "plant"])
def test_goal_run_reaches_three_waypoints_in_a_row_on_the_emulated_table(
    sil_factory, tmp_path, observer
):
    """`run --goal-file` walks the table through three waypoints, one after another, and
    records them, the goal under way and the path. The goal policy is the committed forward
    policy behind a goal input it ignores (`write_goal_wrapper`): what is tested is the host's
    part, the waypoints' sequencing, their account and their recording, not a goto policy."""
    from sim.goals import REACHED_M
    from sim.observation import start_frame_to_world
    from sim.rerun_truss import read_points
    from sim.truss import load_truss

    policy = write_goal_wrapper(tmp_path / "goto.onnx", TABLE_POLICY)
    rrd = tmp_path / "goto.rrd"
    r = _tour(sil_factory, tmp_path, policy, TABLE_WAYPOINTS, observer, "--rrd", str(rrd))
    head = re.match(r"run: goto policy, 3 waypoints, at most (\d+) steps of 1 s", r.stdout)
    assert head, r.stdout[:300]
    n = len(step_masks(r.stdout))
    assert 0 < n < int(head.group(1)) and f"done: {n} steps" in r.stdout
    lines = r.stdout.splitlines()
    report = lines[lines.index(f"goal: reached waypoint 3 of 3, the last, after {n:.1f} s") :]
    for k, (x, y) in enumerate(TABLE_WAYPOINTS):
        assert report[k + 1].startswith(f"waypoint {k + 1} ({x:+.3f}, {y:+.3f}) m: reached after ")
        closest = float(re.search(r"closest ([\d.]+) m", report[k + 1]).group(1))
        assert closest <= REACHED_M
    assert (
        sum(float(re.search(r"reached after ([\d.]+) s", line).group(1)) for line in report[1:4])
        == n
    )
    assert "valves vented" in r.stdout

    summary = summarize_rrd(rrd)
    for entity in ("/goal/waypoints", "/goal/current", "/goal/path"):
        assert entity in summary, f"{entity} missing from {sorted(summary)}"
        assert {"step", "wall_time"} <= summary[entity]["timelines"]
    # The waypoints are drawn where they are in the world: in the start frame of the observed
    # body (its first recorded frame), on the floor, beside the plant when it is observed.
    assert ("/goal" in summary) == (observer == "plant")
    truss = load_truss(ROOT / "examples" / "table.json")
    _, frames = read_points(rrd, f"{observer}/joints", "step")
    origin, *world = start_frame_to_world(
        truss, np.array([[0.0, 0.0], *TABLE_WAYPOINTS])[None], frames[:1]
    )[0]
    world = np.array(world)
    _, drawn = read_points(rrd, "goal/waypoints", "step")
    assert drawn.shape == (1, 3, 3)
    np.testing.assert_allclose(drawn[0, :, :2], world, atol=2e-3)
    np.testing.assert_array_equal(drawn[0, :, 2], 0.0)
    # The goal under way: each waypoint in turn, then cleared when the run ends.
    steps, current = read_points(rrd, "goal/current", "step")
    order = [int(np.argmin(np.linalg.norm(world - c[0, :2], axis=1))) for c in current]
    assert dedup(order) == [0, 1, 2]
    np.testing.assert_allclose(current[:, 0, :2], world[order], atol=1e-5)
    assert steps[-1] == n - 1  # the last step observed the last waypoint; then it is cleared
    # The path: one more centre per step; it ends within reach of the last waypoint.
    path = _strips(rrd, "/goal/path")
    assert [len(p) for p in path] == [*range(1, n + 1), n + 1]
    np.testing.assert_array_equal(path[-1][:, 2], 0.0)
    np.testing.assert_allclose(path[-1][0, :2], origin, atol=2e-3)  # the start's centre
    assert np.linalg.norm(path[-1][-1, :2] - world[2]) <= REACHED_M + 1e-6


README_TOUR = [[0.5, 0.0], [1.0, 0.5], [1.0, 1.0]]  # the README's waypoints file


@pytest.mark.slow
def test_the_committed_goto_policy_walks_the_readme_tour_on_the_emulated_table(
    sil_factory, tmp_path
):
    """The committed goto policy, steering by the emulated table itself (`--observer
    plant`), reaches the README's three waypoints one after another: the goto policy's own
    walk and turns, not a wrapped gait (measured: 90 s of truss time). Steering by the twin
    instead, as on a board, it reaches them too by the twin's account (105 s); the plant,
    which the twin does not see, then ends 0.06-0.33 m from the last waypoint at 10x, the
    link's timing at that speed moving it off the twin's path."""
    r = _tour(
        sil_factory, tmp_path, ROOT / "examples/table_policies/goto.onnx", README_TOUR, "plant"
    )
    assert "goal: reached waypoint 3 of 3, the last, after " in r.stdout, r.stdout[-1500:]
    legs = re.findall(r"waypoint (\d) \(([+-][\d.]+), ([+-][\d.]+)\) m: reached after", r.stdout)
    assert [(int(k), [float(x), float(y)]) for k, x, y in legs] == list(
        enumerate(README_TOUR, start=1)
    )
    assert "valves vented" in r.stdout


@pytest.mark.slow
def test_goal_run_out_of_reach_ends_timed_out_or_stopped(sil_factory, tmp_path):
    """The last waypoint out of the policy's reach: without --steps the run ends when its
    leg's time limit (`sim.goals.time_limit_s`) runs out, with --steps when they run out, and
    says which, waypoint by waypoint. The small goal policy holds one valve state while the
    goal is ahead, and the small truss does not walk on one: a goal 0.6 m ahead stays out of
    reach (the centre comes within 0.574 m, measured); the start, the first waypoint, is
    reached at once."""
    from sim.goals import time_limit_s

    policy = write_goal_policy(tmp_path / "goto.onnx")
    goals = tmp_path / "far.json"
    goals.write_text(json.dumps({"format": "truss-goals/1", "waypoints": [[0, 0], [0.6, 0]]}))
    sil = sil_factory("--policy", str(policy), "--speed", "40")
    limit = time_limit_s(0.6)  # 192 s: 4.8 s of wall time at 40x
    r = host("run", "--port", sil.port, "--policy", str(policy), "--goal-file", str(goals))
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("run: goto policy, 2 waypoints, at most ")
    assert f"done: {limit:.0f} steps" in r.stdout  # the first waypoint took no step
    tail = r.stdout[r.stdout.index("goal: ") :].splitlines()
    assert tail[0] == "goal: waypoint 2 of 2 not reached within its time limit"
    assert tail[1].startswith("waypoint 1 (+0.000, +0.000) m: reached after 0.0 s of 120 s")
    assert tail[2].startswith(
        f"waypoint 2 (+0.600, +0.000) m: not reached after {limit:.1f} s of {limit:.0f} s"
    )
    assert "valves vented" in r.stdout
    assert sil.wait_pins(lambda p: p.mask == 0, 2.0, start=len(sil.pins()) - 1) is not None

    r = host("run", "--port", sil.port, "--policy", str(policy), "--goal", "0.6,0", "--steps", "3")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("run: goto policy, 1 waypoint, at most 3 steps of 1 s")
    tail = r.stdout[r.stdout.index("goal: ") :].splitlines()
    assert tail[0] == "goal: the steps ran out on the way to waypoint 1 of 1"
    assert tail[1].startswith("waypoint 1 (+0.600, +0.000) m: not reached after 3.0 s of 192 s")
    assert "done: 3 steps" in r.stdout and "valves vented" in r.stdout


def test_goal_options_are_refused_before_the_device_is_opened(tmp_path, monkeypatch, capsys):
    """Bad goals, and goals a policy does not take, are one `error:` line naming the option or
    the file and the part, and exit 1, before the port is opened (here a port that cannot
    be). In process, through the command line's own error handling (`run_cli`)."""
    from host.cli import cli
    from sim.cli_errors import run_cli

    goal_policy = str(write_goal_policy(tmp_path / "goto.onnx"))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "truss-goals/1", "waypoints": [[0, 0], [1, "x"]]}))
    cases = [
        (["--policy", goal_policy], "the policy .*goto.onnx takes a goal: give --goal X,Y"),
        (
            ["--policy", str(POLICY), "--goal", "1,0"],
            "the policy .* takes no goal .*: leave out --goal$",
        ),
        (
            ["--policy", str(POLICY), "--goal-file", str(bad)],
            "the policy .* takes no goal .*: leave out --goal-file$",
        ),
        (
            ["--policy", goal_policy, "--goal", "1;0"],
            "--goal '1;0': give the goal as X,Y, two numbers",
        ),
        (
            ["--policy", goal_policy, "--goal", "1,0", "--goal-file", str(bad)],
            "give --goal or --goal-file, not both$",
        ),
        (
            ["--policy", goal_policy, "--goal-file", str(bad)],
            rf"--goal-file {re.escape(str(bad))}: waypoints\[1\] is \[1, 'x'\]",
        ),
        (
            ["--policy", goal_policy, "--goal-file", str(tmp_path / "none.json")],
            "--goal-file .*none.json: file not found",
        ),
    ]
    for args, message in cases:
        monkeypatch.setattr(
            sys, "argv", ["truss-host", "run", "--port", str(tmp_path / "no"), *args]
        )
        with pytest.raises(SystemExit) as e:
            run_cli(cli)
        out, err = capsys.readouterr()
        assert e.value.code == 1 and out == "", (args, out)
        (line,) = err.strip().splitlines()
        assert re.match(f"error: {message}", line), (args, line)
