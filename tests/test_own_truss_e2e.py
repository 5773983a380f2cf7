"""A user's own truss end to end, as README "Your own truss" says: the quadruped example, copied
outside examples/ under another name (so no lookup can fall back on examples/), goes through
check, simulate, a short evolve, train, export and `truss-host run` on the emulator, with no
--truss anywhere."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from codesign.pipeline import Budget, run_pipeline
from export.design_files import load_channels
from export.policy import load_policy
from sim.motion import motion
from sim.rerun_truss import read_points
from sim.truss import load_truss

ROOT = Path(__file__).resolve().parents[1]
QUICK = Budget(
    evolve=("--population", "32", "--generations", "12", "--worlds", "0", "--refine", "0"),
    updates=1,
    sil_speed=5.0,
    workers=1,
    extra_train=("--no-warm-start",),
)


def _codesign(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "codesign.cli", *args], cwd=cwd, capture_output=True, text=True
    )


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_own_walker_goes_through_every_command_without_truss_option(tmp_path):
    doc = json.loads((ROOT / "examples" / "quadruped.json").read_text())
    doc["name"] = "my_walker"  # examples/my_walker.json does not exist
    mine = tmp_path / "my_walker.json"
    mine.write_text(json.dumps(doc))
    truss = load_truss(mine)

    r = _codesign("check", str(mine), cwd=tmp_path)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert f"my_walker: valid {truss.n_nodes} nodes" in r.stdout
    assert "rigid" in r.stdout

    r = _codesign("simulate", str(mine), "--valves", "15,0", "--seconds", "6", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert re.search(r"moved [-+.\d]+ m forward, [-+.\d]+ m left, turned [-+.\d]+ deg", r.stdout)

    rows = run_pipeline(str(mine), tmp_path / "run", QUICK, ("forward",))
    design = tmp_path / "run" / "design"
    policies = tmp_path / "run" / "policies"
    # The design folder and the exported one each hold the exact truss.
    for folder in (design, policies):
        assert load_truss(folder / "truss.json").hash == truss.hash
        load_channels(folder / "channels.json", truss)
    assert load_policy(policies / "forward.onnx").truss.hash == truss.hash
    # The short evolve walks a little, and on the emulator the plant moves as the twin does
    # (a policy of one update from scratch: its objective swings with a degree of heading, so
    # the travel is compared, not the objective).
    replay = json.loads((design / "pareto.json").read_text())["chosen_replay"]["forward"]
    assert replay["forward_m"] > 0.01 and not replay["fallen"], replay
    (row,) = rows
    moved = {
        who: motion(truss, read_points(row.recording, f"{who}/joints", "step")[1])
        for who in ("twin", "plant")
    }
    assert abs(moved["twin"]["forward_m"]) > 0.0  # the policy moved the truss at all
    # The twin steps each acknowledged mask for exactly one control period; the plant switches
    # when the command arrives in wall time, so the two part by a share of the motion (a
    # policy of one update from scratch switches valves at random and turns up to 20 deg).
    twin, plant = moved["twin"], moved["plant"]
    travel = np.hypot(twin["forward_m"], twin["left_m"])
    gap = np.hypot(plant["forward_m"] - twin["forward_m"], plant["left_m"] - twin["left_m"])
    assert gap < 0.02 + 0.3 * travel, moved
    turn = abs(plant["heading_deg"] - twin["heading_deg"])
    assert turn < 3.0 + 0.3 * twin["max_abs_heading_deg"], moved
