"""`truss-codesign simulate`: the trajectory file and the recording hold what they promise."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from sim.rerun_truss import summarize_rrd


def test_simulate_writes_npz_and_recording(tmp_path):
    npz, rrd = tmp_path / "traj.npz", tmp_path / "traj.rrd"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "codesign.cli",
            "simulate",
            "examples/small.json",
            "--valves",
            "7,0",
            "--seconds",
            "6",
            "--sample-seconds",
            "0.5",
            "--out",
            str(npz),
            "--rrd",
            str(rrd),
        ],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    d = np.load(npz)
    assert d["times"].shape == (13,) and d["positions"].shape == (13, 6, 3)
    assert np.allclose(np.diff(d["times"]), 0.5)
    top_z = d["positions"][:, :2, 2]
    assert top_z.max() > top_z[0].max() + 0.02  # pressurised beams lift the top
    summary = summarize_rrd(rrd)
    assert summary["/truss/beams"]["rows"] == 13
    assert "LineStrips3D:colors" in summary["/truss/beams"]["components"]
    assert summary["/truss/joints"]["rows"] == 13
    assert summary["/truss/valve_mask"]["rows"] == 13


def test_simulate_rejects_bad_pattern():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "codesign.cli",
            "simulate",
            "examples/small.json",
            "--valves",
            "1,9",
        ],
        capture_output=True,
        text=True,
    )
    assert out.returncode != 0
    assert "item 1 (9) is out of range 0..7 for 3 channels" in out.stderr


def test_recorded_joints_read_back_match_the_trajectory(tmp_path):
    from sim.rerun_truss import read_points

    npz, rrd = tmp_path / "traj.npz", tmp_path / "traj.rrd"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "codesign.cli",
            "simulate",
            "examples/small.json",
            "--valves",
            "1,2",
            "--seconds",
            "3",
            "--sample-seconds",
            "0.5",
            "--out",
            str(npz),
            "--rrd",
            str(rrd),
        ],
        check=True,
        capture_output=True,
    )
    times, frames = read_points(rrd, "truss/joints", "sim_time")
    d = np.load(npz)
    assert np.allclose(times, d["times"])
    assert np.allclose(frames, d["positions"], atol=1e-6)  # logged as float32
