"""The whole journey at tiny budgets on the small truss: evolve -> train -> export -> SIL
emulator -> truss-host run -> build sheet, and every artefact checked."""

from __future__ import annotations

import subprocess
import sys

import pytest

from codesign.pipeline import TINY, build_sheet_dir, format_rows, run_pipeline
from export.design_files import load_channels, load_sequences
from sim.rerun_truss import summarize_rrd
from sim.truss import load_truss

TRUSS = "examples/small.json"


@pytest.mark.slow
def test_pipeline_end_to_end_on_the_small_truss(tmp_path):
    rows = run_pipeline(TRUSS, tmp_path, TINY, ("forward",))
    truss = load_truss(TRUSS)
    design = tmp_path / "design"
    cmap = load_channels(design / "channels.json", truss)
    seqs = load_sequences(design / "sequences.json", truss, cmap)
    assert "forward" in seqs
    for name in (
        "pareto.json",
        "history.jsonl",
        "evolve.rrd",
        "policy_forward.pt",
        "train_forward.rrd",
    ):
        assert (design / name).is_file(), name
    # The exported policy loads in a process where torch and codesign cannot be imported.
    onnx = tmp_path / "policies" / "forward.onnx"
    code = (
        "import sys; sys.modules['torch'] = None; sys.modules['codesign'] = None\n"
        "from export.policy import load_policy\n"
        f"p = load_policy({str(onnx)!r})\n"
        "import numpy as np; print(p(np.zeros((1, p.observation_size), np.float32)).shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"(1, {truss.n_channels})"
    # The host run on the emulator completed and its recording holds the truss, both ways.
    (row,) = rows
    assert row.task == "forward" and row.recording.is_file()
    summary = summarize_rrd(row.recording)
    for entity in (
        "/twin/joints",
        "/twin/beams",
        "/plant/joints",
        "/valves/acked",
        "/valves/commanded",
    ):
        assert summary[entity]["rows"] >= 2, entity
    assert abs(row.policy_emulator - row.policy_sim) < 0.05  # nominal plant = the simulator
    assert "forward" in format_rows(rows)
    # It ends with the design's build sheet.
    sheet = build_sheet_dir(tmp_path)
    for name in ("build_sheet.html", "beams.csv", "joints.csv", "wiring.csv", "parts.csv"):
        assert (sheet / name).is_file(), name


def test_the_demo_plays_the_committed_policies_only_on_the_design_they_were_trained_on(tmp_path):
    """`make demo` reuses examples/table_policies when its search reproduces the committed
    design, and trains when the search gives anything else."""
    import json
    import shutil

    from codesign.pipeline import DEMO, trained_policies

    ref, policies = DEMO.trained
    tasks = ("forward", "turn_left", "lower", "tilt")
    design = tmp_path / "design"
    shutil.copytree(ref, design)
    assert trained_policies(design, DEMO, tasks) == policies
    assert trained_policies(design, TINY, tasks) is None  # no trained policies in the budget
    assert trained_policies(design, DEMO, (*tasks, "turn_right")) is None  # no such policy file
    seqs = json.loads((design / "sequences.json").read_text())
    seqs["tasks"]["forward"]["pattern"][0][0] ^= 1  # another forward gait
    (design / "sequences.json").write_text(json.dumps(seqs))
    assert trained_policies(design, DEMO, tasks) is None
