"""`make demo`: the table from drawing to moving robot, stage by stage, with progress.

Stage 1 (always): simulate the table with a simple valve pattern and write a recording.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

OUT = Path("demo_out")


def stage(title: str, args: list[str]) -> None:
    """Run one CLI step, echoing what it does and how long it took."""
    print(f"\n==> {title}\n    $ {' '.join(args)}", flush=True)
    t0 = time.perf_counter()
    subprocess.run(args, check=True)
    print(f"    ({time.perf_counter() - t0:.1f} s)", flush=True)


def main() -> int:
    OUT.mkdir(exist_ok=True)
    bin_dir = Path(sys.executable).parent
    stage(
        "simulating the table breathing (every active beam on one channel, 3 s in, 3 s out)",
        [str(bin_dir / "truss-codesign"), "simulate", "examples/table.json", "--valves", "1,0",
         "--seconds", "12", "--out", str(OUT / "breathe.npz"), "--rrd", str(OUT / "breathe.rrd")],
    )  # fmt: skip
    print(f"\nrecordings: open with `.venv/bin/rerun {OUT / 'breathe.rrd'}`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
