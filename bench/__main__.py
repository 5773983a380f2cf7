"""`make bench`: every benchmark module's figures, with the machine they were measured on."""

from __future__ import annotations

import importlib
import os
import platform
import sys
import traceback

MODULES = [
    "sim_bench",
    "ga_bench",
    "skip_bench",
    "cluster_bench",
    "rl_bench",
    "host_bench",
    "firmware_bench",
]


def machine() -> str:
    cpu = "unknown cpu"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def main() -> int:
    print(f"machine: {machine()}")
    failed = False
    for name in MODULES:
        try:
            mod = importlib.import_module(f"bench.{name}")
        except ModuleNotFoundError as e:
            print(f"\n[{name}] not available ({e.name} missing)")
            continue
        print(f"\n[{name}]")
        try:
            for row in mod.run():
                print(
                    f"  {row['name']:<44} {row['value']:>12.3f} {row['unit']:<22} {row.get('detail', '')}"
                )
        except Exception:
            failed = True
            traceback.print_exc()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
