"""`truss-codesign evolve` from the command line: a small run end to end with resume and
Ctrl-C, the replay of its design by `simulate`, and what it says: a truss it cannot work on
is one `error:` line (no traceback), a generation that all fell is a warning with the settle
test's verdict, a fall prints as `fell`, and a run without a posture task prints no posture
phase."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

from click.testing import CliRunner
from ga_helpers import SMALL, SMALL_PATH, TASK_NAMES

from codesign.commands import evolve as evolve_cmd
from codesign.ga import GA
from codesign.search import format_measures
from export.design_files import load_channels, load_sequences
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


def _invoke(args: list[str]):
    from codesign.cli import cli

    return CliRunner().invoke(cli, ["evolve", SMALL_PATH, *args], catch_exceptions=False)


def _args(out: Path, gens: int, specialists: int = 0) -> list[str]:
    total = gens + len(TASK_NAMES) * specialists  # --generations counts the specialist phase too
    return [
        "--tasks",
        ",".join(TASK_NAMES),
        "--population",
        "6",
        "--generations",
        str(total),
        "--loop",
        "2",
        "--steps",
        "2",
        "--workers",
        "1",
        "--refine",
        "1",
        "--specialists",
        str(specialists),
        "--out",
        str(out),
    ]


def test_evolve_end_to_end_and_resume(tmp_path: Path, short_tasks) -> None:
    out = tmp_path / "run"
    r = _invoke(_args(out, 2, specialists=1))  # 3 one-task generations, then 2 of all tasks
    assert r.exit_code == 0, r.output
    assert "gen    1/5 [specialist:_ga_forward]" in r.output and "gen    5/5  " in r.output
    for f in ("channels.json", "sequences.json", "pareto.json", "history.jsonl", "evolve.rrd"):
        assert (out / f).exists(), f
    cmap = load_channels(out / "channels.json", SMALL)
    seqs = load_sequences(out / "sequences.json", SMALL, cmap)
    assert set(seqs) == set(TASK_NAMES) and seqs["_ga_turn"].pattern.shape == (2, 3)
    pareto = json.loads((out / "pareto.json").read_text())
    assert pareto["format"] == "truss-pareto/1" and pareto["members"]
    assert [s["folder"] for s in pareto["starts"]] == ["start1", "start2"]  # the two starts
    assert all((out / f"start{n}" / "checkpoint.json").exists() for n in (1, 2))
    assert set(pareto["members"][pareto["chosen"]]["objectives"]) == set(TASK_NAMES)
    from sim.rerun_truss import summarize_rrd

    rrd = summarize_rrd(out / "evolve.rrd")
    assert rrd["/objectives/_ga_turn/best"]["rows"] == 3  # its specialist generation too
    assert "generation" in rrd["/objectives/_ga_turn/best"]["timelines"]
    assert "generation" not in rrd["/replay/_ga_turn/joints"]["timelines"]
    assert _invoke(_args(out, 2, 1)).exit_code != 0  # refuses to overwrite without --resume
    r = _invoke([*_args(out, 3, 1), "--resume"])
    assert r.exit_code == 0, r.output
    assert "resuming at generation 5" in r.output
    hist = [json.loads(ln) for ln in (out / "history.jsonl").read_text().splitlines()]
    assert [h["generation"] for h in hist] == [1, 2, 3, 4, 5, 6]
    straight = tmp_path / "straight"
    assert _invoke(_args(straight, 3, 1)).exit_code == 0
    a = json.loads((out / "pareto.json").read_text())
    b = json.loads((straight / "pareto.json").read_text())
    assert a["members"] == b["members"] and a["evaluations"] == b["evaluations"]


def test_ctrl_c_keeps_the_last_generation(tmp_path: Path, monkeypatch, short_tasks) -> None:
    calls = {"n": 0}
    real = GA.step

    def interrupting(self):  # Ctrl-C as the third generation starts
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(GA, "step", interrupting)
    out = tmp_path / "run"
    r = CliRunner().invoke(evolve_cmd.evolve, [SMALL_PATH, *_args(out, 5), "--no-rrd"])
    assert r.exit_code == 130
    assert "stopped by Ctrl-C after generation 2" in r.output
    ck = json.loads((out / "checkpoint.json").read_text())
    assert ck["generation"] == 2
    assert (out / "channels.json").exists()
    assert len((out / "history.jsonl").read_text().splitlines()) == 2


def test_simulate_replays_a_designed_task(tmp_path: Path, short_tasks) -> None:
    out = tmp_path / "run"
    assert _invoke([*_args(out, 1), "--no-rrd"]).exit_code == 0
    from codesign.cli import cli

    args = [
        "simulate",
        SMALL_PATH,
        "--channels",
        str(out / "channels.json"),
        "--sequences",
        str(out / "sequences.json"),
        "--task",
        "_ga_turn",
    ]
    r = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert "simulated 3.0 s" in r.output and "turn_error_deg=" in r.output
    pareto = json.loads((out / "pareto.json").read_text())
    replayed = pareto["chosen_replay"]["_ga_turn"]["objective"]
    assert f"objective {replayed:.4g} deg" in r.output
    for task in TASK_NAMES:  # every measure as evolve replayed it (same frames: largest tilt...)
        r = CliRunner().invoke(cli, [*args[:-1], task], catch_exceptions=False)
        line = format_measures(task, pareto["chosen_replay"][task])
        assert "  " + line in r.output.splitlines(), (task, line, r.output)
    bad = CliRunner().invoke(cli, [*args[:-1], "fly"])
    assert bad.exit_code != 0 and "no sequence for 'fly'" in bad.output
