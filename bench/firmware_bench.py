"""Firmware figures: command-to-pin latency in the emulator, and flash/RAM use.

Latency is measured in simulated time by the harness (build/firmware/truss-fw-sim), which is
cycle-accurate for the AVR core: from the RXEND report of a SET_VALVES frame (the moment its
closing 0x00 delimiter becomes readable in UDR0, i.e. the last byte has been received) to the
PINS report of the valve pins changing (the first of the PORTD/PORTB writes). It covers the RX
interrupt, the main loop waking from idle sleep, COBS decode, CRC check, dispatch and the
port writes; not the wire time of the frame (12 us per byte at 115200 baud, 8 bytes).
"""

from __future__ import annotations

import statistics
import subprocess
import threading
import time
from pathlib import Path

from host.device import DeviceClient

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "firmware"
ELF = BUILD / "truss-fw.elf"
HARNESS = BUILD / "truss-fw-sim"
REPEATS = 200


def _sizes() -> tuple[int, int]:
    out = subprocess.run(["avr-size", "-A", str(ELF)], capture_output=True, text=True, check=True)
    sec = {}
    for line in out.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sec[parts[0]] = int(parts[1])
    flash = sec.get(".text", 0) + sec.get(".data", 0)
    ram = sec.get(".data", 0) + sec.get(".bss", 0) + sec.get(".noinit", 0)
    return flash, ram


def _latencies(repeats: int) -> list[float]:
    proc = subprocess.Popen(
        [str(HARNESS), str(ELF)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        bufsize=1,
    )
    lines: list[str] = []
    cond = threading.Condition()

    def reader():
        for line in proc.stdout:
            with cond:
                lines.append(line.split())
                cond.notify_all()

    try:
        port = proc.stdout.readline().strip()
        threading.Thread(target=reader, daemon=True).start()
        client = DeviceClient(port)
        client.connect()
        client.config(2000)
        out = []
        for i in range(repeats):
            mask = 0xA5 if i % 2 == 0 else 0x5A
            with cond:
                start = len(lines)
            client.set_valves(mask)
            want = f"mask=0x{mask:02x}"
            with cond:
                cond.wait_for(lambda w=want, s=start: any(w in ln for ln in lines[s:]), timeout=1.0)
                new = lines[start:]
            pins = next(ln for ln in new if ln[0] == "PINS" and ln[2] == want)
            t_pins = int(pins[1].split("=")[1])
            t_rx = max(
                int(ln[1].split("=")[1])
                for ln in new
                if ln[0] == "RXEND" and int(ln[1].split("=")[1]) <= t_pins
            )
            out.append(float(t_pins - t_rx))
        client.close()
        return out
    finally:
        proc.terminate()
        proc.wait(5)


def run() -> list[dict]:
    if not (ELF.exists() and HARNESS.exists()):
        subprocess.run(["make", "-C", str(ROOT / "firmware"), "all"], check=True)
    flash, ram = _sizes()
    t0 = time.monotonic()
    lat = _latencies(REPEATS)
    wall = time.monotonic() - t0
    detail = f"simulated, median of {len(lat)} SET_VALVES; RXEND of the frame -> PINS"
    return [
        {
            "name": "firmware command-to-pin latency (median)",
            "value": statistics.median(lat),
            "unit": "us",
            "detail": detail,
        },
        {
            "name": "firmware command-to-pin latency (max)",
            "value": max(lat),
            "unit": "us",
            "detail": f"min {min(lat):.0f} us; {len(lat)} commands in {wall:.1f} s wall clock",
        },
        {
            "name": "firmware flash (.text + .data)",
            "value": float(flash),
            "unit": "bytes",
            "detail": f"{100 * flash / 32768:.1f}% of 32 KB, budget 8192",
        },
        {
            "name": "firmware static RAM (.data + .bss + .noinit)",
            "value": float(ram),
            "unit": "bytes",
            "detail": f"{100 * ram / 2048:.1f}% of 2 KB, budget 1024",
        },
    ]


if __name__ == "__main__":
    for row in run():
        print(row)
