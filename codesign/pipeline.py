"""The whole journey, as a user would type it: evolve -> train -> export -> SIL emulator ->
`truss-host run`, then one table of measures and the design's build sheet. `make demo` runs it
on the table with the default search; the end-to-end test runs it on the small truss with a
budget of seconds.

Training at the default budget takes 1-12 min per task on 2 cores, so the demo's budget names
the committed design and its policies (`Budget.trained`): the search's budget is counted in
work, so seed 0 reproduces the committed design on any machine, and then the pipeline plays the
policies `truss-codesign train` made for it instead of training again. A search that gives
another design (another seed, another truss) trains its own policies with the budget's updates.

Every stage is the real command line in a subprocess, so the pipeline proves the commands, the
files between them and the host's independence from torch, not just the library calls.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from codesign.tasks import get_task
from sim.engine import Trajectory
from sim.jsonio import read_json
from sim.rerun_truss import read_points
from sim.truss import load_truss

BIN = Path(sys.executable).parent


@dataclass(frozen=True)
class Budget:
    """How much search and learning the pipeline may spend."""

    evolve: tuple[str, ...]  # evolve's options beyond the task list (() = its default search)
    updates: int | None  # PPO updates per task (None: the train command's budget)
    sil_speed: float  # emulator speed, x real time
    workers: int = 2
    extra_train: tuple[str, ...] = field(default=())
    trained: tuple[Path, Path] | None = None
    """(design folder, policy folder): policies `<task>.onnx` trained on that design, played
    instead of training when the search reproduces the design (same channels and sequences)."""

    def describe(self) -> str:
        return " ".join(self.evolve) or "the default search budget"


DEMO = Budget(
    evolve=(),
    updates=6,
    sil_speed=5.0,
    trained=(Path("examples/table_design"), Path("examples/table_policies")),
)
TINY = Budget(
    evolve=(
        "--population",
        "8",
        "--generations",
        "2",
        "--worlds",
        "1",
        "--refine",
        "2",
        "--refine-candidates",
        "1",
    ),
    updates=2,
    sil_speed=5.0,
    workers=1,
)


@dataclass
class Row:
    """One task's line of the final table: the task objective in its units and whether the
    task's goal (`Task.goal`) is met, open loop and by the policy in the simulator, and by the
    policy on the emulator."""

    task: str
    units: str
    open_loop: float
    policy_sim: float
    policy_emulator: float
    recording: Path
    met: tuple[bool, bool, bool] = (False, False, False)


def say(text: str) -> None:
    print(text, flush=True)


def stage(title: str, args: list[str], env: dict | None = None) -> None:
    """Run one command, echoing what it does and how long it took; fail loudly."""
    say(f"\n==> {title}\n    $ {' '.join(args)}")
    t0 = time.perf_counter()
    subprocess.run(args, check=True, env=env)
    say(f"    done in {time.perf_counter() - t0:.1f} s")


def tool(name: str) -> str:
    return str(BIN / name)


def emulator_measure(
    truss_path: str, task_name: str, rrd: Path, period_s: float
) -> tuple[float, bool]:
    """The task objective of the plant's motion as the host run recorded it (`plant/joints`),
    and whether it meets the task's goal."""
    truss = load_truss(truss_path)
    steps, frames = read_points(rrd, "plant/joints", "step")
    traj = Trajectory(
        times=steps * period_s,
        positions=frames[:, None],
        valves=np.zeros((len(steps), 1, truss.n_channels), dtype=bool),
        z_min=frames[:, :, 2].min(axis=0)[None],
    )
    task = get_task(task_name)
    m = task.measure(truss, traj)
    return float(task.objective(truss, traj)[0]), bool(task.met(m)[0])


class OnnxAgent:
    """An exported policy file acting as the evaluator's agent (argmax actions), so the
    simulator measures the very file the host runs."""

    def __init__(self, path: Path) -> None:
        from export.policy import load_policy

        self.policy = load_policy(path)

    def act_deterministic(self, obs):
        import torch

        return torch.as_tensor(self.policy.run(obs.numpy())["action"])


def simulator_measures(
    design_dir: Path, task_name: str, policy: Path
) -> tuple[float, float, float, bool, bool]:
    """Nominal objective of the open-loop sequence and of the exported policy, the policy's
    control period (s), and whether each meets the task's goal."""
    from codesign.design_folder import load_design
    from codesign.policy_eval import evaluation

    design = load_design(design_dir)
    task = get_task(task_name)
    agent = OnnxAgent(policy)
    period = agent.policy.control_period
    res = evaluation(design, task, agent, period, episodes=1)
    ol, po = res["open-loop nominal"], res["policy nominal"]
    return (
        float(ol["objective"][0]),
        float(po["objective"][0]),
        period,
        bool(task.met(ol)[0]),
        bool(task.met(po)[0]),
    )


class Emulator:
    """`truss-host sil` in the background: its pty (first stdout line) and plant socket."""

    def __init__(self, channels: Path, speed: float, sock: Path) -> None:
        # No --truss: the emulator finds the truss beside channels.json, as every command does.
        args = [
            tool("truss-host"),
            "sil",
            "--channels",
            str(channels),
            "--speed",
            str(speed),
            "--link",
            str(sock),
        ]
        say(f"    $ {' '.join(args)} &")
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline().strip()
        if not line.startswith("/dev/"):
            self.stop()
            raise RuntimeError(f"the SIL emulator did not print its port (got {line!r})")
        self.port = line
        self.sock = sock

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def run_pipeline(
    truss_path: str, out: Path, budget: Budget, tasks: tuple[str, ...], seed: int = 0
) -> list[Row]:
    """Evolve, train, export and run every task on the emulator, then write the design's build
    sheet; returns the table's rows."""
    out.mkdir(parents=True, exist_ok=True)
    design = out / "design"
    stage(
        f"evolving channels and sequences for {', '.join(tasks)} ({budget.describe()})",
        [
            tool("truss-codesign"),
            "evolve",
            truss_path,
            "--tasks",
            ",".join(tasks),
            "--seed",
            str(seed),
            "--workers",
            str(budget.workers),
            "--out",
            str(design),
            *budget.evolve,
        ],
    )
    policies = trained_policies(design, budget, tasks)
    if policies is not None:
        say(
            f"\n==> the search reproduced {budget.trained[0]}: playing the policies trained on "
            f"it ({policies}) instead of training again (`truss-codesign train {design} --task "
            "TASK --randomize` makes them, 1-12 min per task on 2 cores)"
        )
    else:
        policies = out / "policies"
        train_and_export(design, policies, budget, tasks, seed)
    rows = []
    for task in tasks:
        say(f"\n==> measuring {task} in the simulator")
        onnx = policies / f"{task}.onnx"
        open_loop, policy_sim, period, ol_met, po_met = simulator_measures(design, task, onnx)
        say(f"\n==> running {task} on the SIL emulator at {budget.sil_speed:g}x real time")
        sock = out / f"plant_{task}.sock"
        if sock.exists():
            sock.unlink()
        emu = Emulator(design / "channels.json", budget.sil_speed, sock)
        rrd = out / f"run_{task}.rrd"
        try:
            stage(
                f"truss-host run {task}",
                [
                    tool("truss-host"),
                    "run",
                    "--port",
                    emu.port,
                    "--policy",
                    str(onnx),
                    "--link",
                    str(sock),
                    "--rrd",
                    str(rrd),
                ],
            )
        finally:
            emu.stop()
        emu_obj, emu_met = emulator_measure(truss_path, task, rrd, period)
        rows.append(
            Row(
                task,
                get_task(task).units,
                open_loop,
                policy_sim,
                emu_obj,
                rrd,
                (ol_met, po_met, emu_met),
            )
        )
    stage(
        "writing the build sheet of the design (joints, ports, air paths, wiring, parts)",
        [
            tool("truss-codesign"),
            "build-sheet",
            str(design),
            "--truss",
            truss_path,
            "--out",
            str(build_sheet_dir(out)),
        ],
    )
    return rows


def trained_policies(design: Path, budget: Budget, tasks: tuple[str, ...]) -> Path | None:
    """The budget's policy folder when `design` is its trained design (same channel map and
    sequences) and holds a policy for every task; None otherwise."""
    if budget.trained is None:
        return None
    ref, policies = budget.trained
    for name in ("channels.json", "sequences.json"):
        if read_json(design / name) != read_json(ref / name):
            return None
    return policies if all((policies / f"{t}.onnx").is_file() for t in tasks) else None


def train_and_export(
    design: Path, policies: Path, budget: Budget, tasks: tuple[str, ...], seed: int
) -> None:
    """Train a policy per task with the budget's updates and export them to `policies`."""
    for task in tasks:
        upd = [] if budget.updates is None else ["--updates", str(budget.updates)]
        start = "its rollout expert" if not get_task(task).pose else "the GA's sequence"
        how = (
            "from scratch"
            if "--no-warm-start" in budget.extra_train
            else f"warm-started from {start}"
        )
        stage(
            f"training a closed-loop policy for {task} (PPO, {how})",
            [
                tool("truss-codesign"),
                "train",
                str(design),
                "--task",
                task,
                "--seed",
                str(seed),
                *upd,
                *budget.extra_train,
            ],
        )
    stage(
        "exporting every policy to ONNX (and the sequences for playback)",
        [tool("truss-codesign"), "export", str(design), "--all", "--out", str(policies)],
    )


def build_sheet_dir(out: Path) -> Path:
    """Where `run_pipeline` writes the design's build sheet."""
    return out / "build_sheet"


def format_rows(rows: list[Row]) -> str:
    """The closing table: per task its goal and, open loop and by the policy in the simulator
    and by the policy on the emulator, the objective and met or MISSED; then one verdict."""

    def cell(v: float, ok: bool) -> str:
        return f"{v:.3f} {'met' if ok else 'MISSED'}"

    head = (
        f"{'task':<11}{'units':<6}{'open-loop (sim)':>18}{'policy (sim)':>18}"
        f"{'policy (emulator)':>19}  goal"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r.task:<11}{r.units:<6}{cell(r.open_loop, r.met[0]):>18}"
            f"{cell(r.policy_sim, r.met[1]):>18}{cell(r.policy_emulator, r.met[2]):>19}"
            f"  {get_task(r.task).goal}"
        )
    missed = [r.task for r in rows if not r.met[2]]
    lines.append(
        "every target is met on the emulator"
        if not missed
        else f"missed on the emulator: {', '.join(missed)}"
    )
    return "\n".join(lines)


def main() -> int:
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    out = Path("demo_out")
    t0 = time.perf_counter()
    tasks = ("forward", "turn_left", "lower", "tilt")
    rows = run_pipeline("examples/table.json", out, DEMO, tasks)
    say("\n" + format_rows(rows))
    say("\nEach measure is the task's objective (in its units):")
    for task in tasks:
        say(f"  {task}: {get_task(task).description}")
    say(f"\nrecordings (open with `.venv/bin/rerun FILE`):\n  {out / 'design' / 'evolve.rrd'}")
    for r in rows:
        train_rrd = out / "design" / f"train_{r.task}.rrd"
        say(f"  {train_rrd}\n  {r.recording}" if train_rrd.is_file() else f"  {r.recording}")
    sheet = build_sheet_dir(out) / "build_sheet.html"
    say(f"\nbuild sheet (open in a browser; CSV files beside it):\n  {sheet}")
    say(f"\ndemo finished in {(time.perf_counter() - t0) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
