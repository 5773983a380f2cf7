"""What `truss-codesign evolve` says: a truss it cannot work on is one `error:` line (no
traceback), a generation that all fell is a warning with the settle test's verdict, a fall
prints as `fell`, and a run without a posture task prints no posture phase."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

from sim.jsonio import read_json
from sim.truss import load_truss

QUADRUPED = read_json("examples/quadruped.json")
FAST = ["--population", "4", "--generations", "1", "--workers", "1", "--no-rrd"]


def _evolve(truss: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "codesign.cli", "evolve", str(truss), "--out", str(out), *args],
        capture_output=True,
        text=True,
    )


def _write(doc: dict, path: Path) -> Path:
    path.write_text(json.dumps(doc))
    return path


def test_a_truss_without_a_buildable_layout_is_one_error_line(tmp_path):
    doc = copy.deepcopy(QUADRUPED)
    body = doc["groups"]["body"]
    cross = next(
        k
        for k, (a, b) in enumerate(doc["beams"])
        if a in body and b in body and doc["nodes"][a][1] == -doc["nodes"][b][1] != 0
    )
    doc["passive_beams"].remove(cross)  # active, its own mirror, and no self-mirrored channel
    path = _write(doc, tmp_path / "walker.json")
    r = _evolve(path, tmp_path / "run", "--tasks", "forward", *FAST)
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"error: {path}: channels: beams {cross} are active and their own ")
    assert not (tmp_path / "run").exists()  # refused before any work


def test_resuming_a_run_of_another_truss_is_one_error_line(tmp_path):
    out = tmp_path / "run"
    r = _evolve(Path("examples/small.json"), out, "--tasks", "forward", "--refine", "0", *FAST)
    assert r.returncode == 0, r.stderr
    assert load_truss(out / "truss.json").hash == load_truss("examples/small.json").hash
    r = _evolve(Path("examples/quadruped.json"), out, "--tasks", "forward", "--resume", *FAST)
    assert r.returncode == 1
    (line,) = r.stderr.strip().splitlines()
    assert line == "error: checkpoint: made for another truss"
    assert load_truss(out / "truss.json").hash == load_truss("examples/small.json").hash
    # A truss.json that is not the folder's truss is named as such by every later command.
    (out / "truss.json").write_text(Path("examples/quadruped.json").read_text())
    r = subprocess.run(
        [sys.executable, "-m", "codesign.cli", "train", str(out), "--task", "forward"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"error: {out / 'truss.json'}: another truss (hash "), line


def test_a_generation_that_all_fell_is_a_warning_and_a_fall_prints_as_fell(tmp_path):
    doc = copy.deepcopy(QUADRUPED)
    top = max(p[2] for p in doc["nodes"])
    for p in doc["nodes"]:
        p[2] = round(top - p[2], 6)  # upside down: its body rests on the ground
    path = _write(doc, tmp_path / "walker.json")
    r = _evolve(path, tmp_path / "run", "--tasks", "forward", "--refine", "0", *FAST)
    assert r.returncode == 0, r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning: ")]
    assert len(warnings) == 2, r.stderr
    assert warnings[0].startswith("warning: every design of generation 1 fell in every task")
    assert "rest on the ground" in warnings[0] and f"truss-codesign check {path}" in warnings[0]
    assert warnings[1] == "warning: the chosen design fell in forward: it does not do that task"
    assert "best: forward fell" in r.stdout
    assert "objective=fell" in r.stdout and "FALLEN" in r.stdout
    # The forward task's fall penalty (-5) is never shown as a score.
    assert "forward -5" not in r.stdout and "objective=-5" not in r.stdout


def test_no_posture_phase_without_a_posture_task(tmp_path):
    brief = ["--specialists", "0", "--refine", "1", "--refine-candidates", "1", *FAST]
    r = _evolve(Path("examples/small.json"), tmp_path / "run", "--tasks", "forward", *brief)
    assert r.returncode == 0, r.stderr
    assert "refined candidate 1" in r.stdout
    assert "held states" not in r.stdout and "posture floor" not in r.stdout
    r = _evolve(Path("examples/small.json"), tmp_path / "run2", "--tasks", "forward,lower", *brief)
    assert r.returncode == 0, r.stderr
    assert "held states of candidate 1" in r.stdout  # the triage runs when a posture is asked
