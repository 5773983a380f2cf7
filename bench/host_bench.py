"""Host loop overhead per control step (policy inference, twin step, link round trip, whole
loop against the SIL emulator) and the SIL plant's real-time factor on the table."""

from __future__ import annotations

import io
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.backends import backend
from host.link import DeviceLink
from host.plant import Plant, default_channels
from host.runner import StatusLine, run_policy
from host.twin import Twin
from sim.truss import load_truss

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "tests" / "data" / "small_policy.onnx"
HARNESS = ROOT / "build" / "firmware" / "truss-fw-sim"
ELF = ROOT / "build" / "firmware" / "truss-fw.elf"
REPEATS = 5


def _median_ms(fn, n: int) -> float:
    """Median wall milliseconds of fn() over n calls (after one warm-up)."""
    fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)) * 1000.0


def _start(cmd: list[str]) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    assert proc.stdout is not None
    port = proc.stdout.readline().strip()
    # Keep the report lines drained so the emulator never blocks on a full pipe.
    import threading

    threading.Thread(target=proc.stdout.read, daemon=True).start()
    return proc, port


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _truss_host() -> list[str]:
    exe = Path(sys.executable).with_name("truss-host")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "host.cli"]


def _round_trip(port: str, n: int = 200) -> float:
    link = DeviceLink(port, reconnect_s=0)
    link.connect()
    link.take_control()
    masks = iter(range(10**9))
    try:
        return _median_ms(lambda: link.set_valves(next(masks) & 0x07), n)
    finally:
        link.close()


def plant_rtf(truss_path: str, seconds: float = 5.0) -> tuple[float, float]:
    """Simulated seconds per compute second of the SIL plant, and µs per 1 ms step (median)."""
    truss = load_truss(ROOT / truss_path)
    plant = Plant(truss, default_channels(truss))
    plant.set_mask(0b101)
    rates = []
    for _ in range(REPEATS):
        t = time.perf_counter()
        plant.advance_to(plant.sim.time + seconds)
        rates.append(seconds / (time.perf_counter() - t))
    rtf = float(np.median(rates))
    return rtf, plant.sim.dt / rtf * 1e6


def emulator_flat_out(seconds: float = 4.0) -> dict:
    """The whole `truss-host sil` process at --speed 1000 on the table: the speed it achieved
    (plant, wire loop and all), from its exit line."""
    import re
    import signal

    proc = subprocess.Popen(
        [*_truss_host(), "sil", "--truss", "examples/table.json", "--speed", "1000"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(seconds)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    m = re.search(r"at ([\d.]+)x real time", err)
    return {
        "name": "SIL emulator flat out (table)",
        "value": float(m.group(1)) if m else 0.0,
        "unit": "x real time",
        "detail": f"truss-host sil --speed 1000 for {seconds:g} s, "
        "speed achieved including startup",
    }


def run() -> list[dict]:
    from export.policy import load_policy

    out: list[dict] = []
    policy = load_policy(POLICY)
    twin = Twin(policy.truss, policy.channels)
    obs = twin.observation(0.0)
    out.append(
        {
            "name": "host policy inference (small)",
            "value": _median_ms(lambda: policy(obs), 500),
            "unit": "ms/step",
            "detail": "onnxruntime CPU, one observation, median of 500",
        }
    )
    out.append(
        {
            "name": "host observation build (small)",
            "value": _median_ms(lambda: twin.observation(0.5), 500),
            "unit": "ms/step",
            "detail": "sim.observation.build_observation from the twin, median of 500",
        }
    )
    out.append(
        {
            "name": "host twin step (small, 1 s period)",
            "value": _median_ms(lambda: twin.step(0b011, policy.control_period), REPEATS * 4),
            "unit": "ms/step",
            "detail": f"B=1 simulator, {policy.control_period:g} s simulated",
        }
    )
    table = load_truss(ROOT / "examples" / "table.json")
    twin_ms = {}
    for name in ("numpy", "compiled"):
        with backend(name):
            ttwin = Twin(table, default_channels(table))
            twin_ms[name] = _median_ms(
                lambda t=ttwin: t.step(0b010101, table.step_seconds), REPEATS
            )
        out.append(
            {
                "name": f"host twin step (table, 3 s period, {name})",
                "value": twin_ms[name],
                "unit": "ms/step",
                "detail": "B=1 simulator, 3 s simulated (the table's step)",
            }
        )
    out.append(
        {
            "name": "host twin step compiled speed-up (table)",
            "value": twin_ms["numpy"] / twin_ms["compiled"],
            "unit": "x",
            "detail": "same run",
        }
    )

    proc, port = _start(
        [
            *_truss_host(),
            "sil",
            "--truss",
            "examples/small.json",
            "--policy",
            str(POLICY),
            "--speed",
            "1",
        ]
    )
    try:
        out.append(
            {
                "name": "host link round trip (SIL emulator)",
                "value": _round_trip(port),
                "unit": "ms",
                "detail": "SET_VALVES -> ACK over a pty, median of 200",
            }
        )
        link = DeviceLink(port, reconnect_s=0, on_note=lambda msg: None)  # it runs late
        link.connect(channels=policy.n_channels)
        link.take_control()
        link.start_keepalive()
        try:
            # speed 1000: no waiting between steps, so every step costs only the loop itself.
            res = run_policy(link, policy, steps=40, speed=1000.0, status=StatusLine(io.StringIO()))
        finally:
            link.close()
        med = res.timing_medians()
        parts = ", ".join(f"{k} {v:.2f}" for k, v in med.items() if k != "loop")
        out.append(
            {
                "name": "host loop overhead per step (small, SIL)",
                "value": med["loop"],
                "unit": "ms/step",
                "detail": f"median of 40 steps: {parts} ms",
            }
        )
    finally:
        _stop(proc)

    if HARNESS.exists() and ELF.exists():
        proc, port = _start([str(HARNESS), str(ELF)])
        try:
            out.append(
                {
                    "name": "host link round trip (firmware in simavr)",
                    "value": _round_trip(port, 100),
                    "unit": "ms",
                    "detail": "SET_VALVES -> ACK, simulated 115200 baud, median of 100",
                }
            )
        finally:
            _stop(proc)

    out.append(emulator_flat_out())
    for name in ("table", "small"):
        for be in ("numpy", "compiled"):
            with backend(be):
                rtf, us = plant_rtf(f"examples/{name}.json")
            out.append(
                {
                    "name": f"SIL plant real-time factor ({name}, {be})",
                    "value": rtf,
                    "unit": "x real time",
                    "detail": f"{us:.1f} µs per 1 ms step, B=1, "
                    f"median of {REPEATS} x 5 s simulated",
                }
            )
    return out


if __name__ == "__main__":
    for row in run():
        print(f"{row['name']:<44} {row['value']:>10.3f} {row['unit']:<14} {row['detail']}")
