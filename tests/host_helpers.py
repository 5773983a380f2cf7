"""Helpers of the host end-to-end tests: start `truss-host sil`, collect its report lines,
run host commands, and write a goal-conditioned policy without torch."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "tests" / "data" / "small_policy.onnx"
SMALL = ROOT / "examples" / "small.json"
HARNESS = ROOT / "build" / "firmware" / "truss-fw-sim"
ELF = ROOT / "build" / "firmware" / "truss-fw.elf"
LINE = re.compile(r"^(PINS|RESET|RXEND) t_us=(\d+)(?: mask=0x([0-9a-fA-F]+))?(?: cause=(\S+))?")
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
GOAL_AHEAD_MASK = 0b101  # what `write_goal_policy`'s policy commands for a goal ahead
GOAL_ELSE_MASK = 0b010  # ... and for a goal level with the body centre or behind it


def truss_host() -> list[str]:
    exe = Path(sys.executable).with_name("truss-host")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("truss-host")
    return [found] if found else [sys.executable, "-m", "host.cli"]


@dataclass
class Report:
    kind: str
    t_us: int
    mask: int | None
    seen: float  # time.monotonic() when the test read the line


@dataclass
class Sil:
    """A running emulator: its port and the report lines it printed."""

    proc: subprocess.Popen
    port: str
    reports: list[Report] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)

    def pins(self) -> list[Report]:
        with self.cond:
            return [r for r in self.reports if r.kind == "PINS"]

    def masks(self) -> list[int]:
        return [r.mask for r in self.pins() if r.mask is not None]

    def wait_pins(self, pred, timeout: float, start: int = 0) -> Report | None:
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for r in [r for r in self.reports if r.kind == "PINS"][start:]:
                    if pred(r):
                        return r
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        time.sleep(0.05)
        return self.proc.returncode


def _read(sil: Sil) -> None:
    assert sil.proc.stdout is not None
    for line in sil.proc.stdout:
        now = time.monotonic()
        m = LINE.match(line)
        with sil.cond:
            sil.lines.append(line)
            if m:
                kind, t, mask, _ = m.groups()
                sil.reports.append(Report(kind, int(t), int(mask, 16) if mask else None, now))
            sil.cond.notify_all()


def start_sil(*args: str, stderr_path: Path | None = None) -> Sil:
    """`truss-host sil ARGS`, once it printed its pty path."""
    err = open(stderr_path, "w") if stderr_path else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(
        [*truss_host(), "sil", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=err,
        text=True,
        bufsize=1,
        env=ENV,
    )
    first: list[str] = []
    t = threading.Thread(target=lambda: first.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(30)
    if not first or not first[0].startswith("/"):
        proc.kill()
        raise RuntimeError(f"truss-host sil printed no port (got {first})")
    sil = Sil(proc, first[0].strip())
    threading.Thread(target=_read, args=(sil,), daemon=True).start()
    return sil


def host(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run a truss-host command to its end."""
    return subprocess.run(
        [*truss_host(), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=ENV,
    )


def _default_sigint() -> None:
    # A test suite started in the background by a non-interactive shell (`make test &`)
    # inherits SIGINT ignored, and so would the host, whose Python then never raises
    # KeyboardInterrupt: give the child the disposition a terminal's Ctrl-C meets.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def spawn_host(*args: str) -> subprocess.Popen:
    """Start a truss-host command without waiting for it (SIGINT at its default)."""
    return subprocess.Popen(
        [*truss_host(), *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        preexec_fn=_default_sigint,
    )


def step_masks(stdout: str) -> list[int]:
    """The acknowledged masks of a run's status lines, in order."""
    return [int(m, 16) for m in re.findall(r"^step \d+/\d+ mask 0x([0-9a-f]+)", stdout, re.M)]


def dedup(seq: list[int]) -> list[int]:
    out: list[int] = []
    for x in seq:
        if not out or out[-1] != x:
            out.append(x)
    return out


def is_subsequence(small: list[int], big: list[int]) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


def write_goal_policy(path: Path, size: int | None = None, goal: bool = True) -> Path:
    """A goal-conditioned policy for examples/small.json with the small policy's channel map,
    built with `onnx.helper` (no torch) and sealed with the metadata `export.onnx_export`
    writes (`goal`: the metadata's goal flag and layout). It commands `GOAL_AHEAD_MASK` when
    the observed goal is ahead (its forward coordinate, the observation's second last value,
    is above 0), else `GOAL_ELSE_MASK`. `size`: the input's length (default: the layout's)."""
    import numpy as np
    from onnx import TensorProto, helper, numpy_helper

    from export.onnx_export import OPSET, policy_metadata, write_policy_model
    from export.policy import load_policy
    from sim.observation import observation_size

    small = load_policy(POLICY)
    truss, C = small.truss, small.n_channels
    D = observation_size(truss, goal) if size is None else size

    def const(name: str, value) -> object:
        return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(value, name))

    def bits(mask: int) -> np.ndarray:
        return ((mask >> np.arange(C)) & 1).astype(np.float32)[None]

    def logits(mask: int) -> np.ndarray:
        return np.where(np.arange(1 << C) == mask, 1.0, 0.0).astype(np.float32)[None]

    nodes = [
        const("index", np.array(D - 2, dtype=np.int64)),
        const("zero", np.array(0.0, dtype=np.float32)),
        const("axes", np.array([1], dtype=np.int64)),
        const("logits_ahead", logits(GOAL_AHEAD_MASK)),
        const("logits_else", logits(GOAL_ELSE_MASK)),
        const("valves_ahead", bits(GOAL_AHEAD_MASK)),
        const("valves_else", bits(GOAL_ELSE_MASK)),
        helper.make_node("Gather", ["obs", "index"], ["forward"], axis=1),
        helper.make_node("Greater", ["forward", "zero"], ["ahead1"]),
        helper.make_node("Unsqueeze", ["ahead1", "axes"], ["ahead"]),
        helper.make_node("Where", ["ahead", "logits_ahead", "logits_else"], ["logits"]),
        helper.make_node("ArgMax", ["logits"], ["action"], axis=1, keepdims=0),
        helper.make_node("Where", ["ahead", "valves_ahead", "valves_else"], ["bits"]),
        helper.make_node("Cast", ["bits"], ["valves"], to=TensorProto.BOOL),
    ]
    graph = helper.make_graph(
        nodes,
        "goal_sign",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", D])],
        [
            helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["batch", 1 << C]),
            helper.make_tensor_value_info("action", TensorProto.INT64, ["batch"]),
            helper.make_tensor_value_info("valves", TensorProto.BOOL, ["batch", C]),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    cmap_doc = json.loads(small.metadata["channel_map"])
    meta = policy_metadata(truss, cmap_doc, "goto", 1.0, 6.0, goal)
    write_policy_model(model, path, meta)
    return path


def write_goal_wrapper(path: Path, inner: Path) -> Path:
    """A goal-conditioned policy file around the goal-free policy `inner` (a `truss-obs/1` or
    `/2` file without a goal field), built with `onnx.helper` (no torch): its input `obs` is
    the inner observation with the goal field after it, a Slice drops the goal and the inner
    graph decides, so the file acts exactly as `inner` whatever the goal. The metadata is
    `inner`'s (truss, channel map, control period, episode) with the goal layout and task
    `goto`. It stands in for a trained goto policy where a test needs one that walks: waypoints
    along the line `inner` walks are reached one after another."""
    import numpy as np
    import onnx
    from onnx import helper, numpy_helper

    from export.onnx_export import policy_metadata, write_policy_model
    from export.policy import load_policy

    base = load_policy(inner)
    if base.goal:
        raise ValueError(f"{inner}: the policy already takes a goal; wrap one that does not")
    model = onnx.load(str(inner))
    graph = model.graph
    (obs,) = graph.input
    plain = "obs_without_goal"
    for node in graph.node:
        node.input[:] = [plain if name == obs.name else name for name in node.input]
    D = base.observation_size
    graph.initializer.extend(
        [
            numpy_helper.from_array(np.array([0], dtype=np.int64), "goal_cut_starts"),
            numpy_helper.from_array(np.array([D], dtype=np.int64), "goal_cut_ends"),
            numpy_helper.from_array(np.array([1], dtype=np.int64), "goal_cut_axes"),
        ]
    )
    cut = helper.make_node(
        "Slice",
        [obs.name, "goal_cut_starts", "goal_cut_ends", "goal_cut_axes"],
        [plain],
        name="drop_goal",
    )
    graph.node.insert(0, cut)
    obs.type.tensor_type.shape.dim[1].dim_value = D + 2
    cmap_doc = json.loads(base.metadata["channel_map"])
    meta = policy_metadata(
        base.truss, cmap_doc, "goto", base.control_period, base.episode_seconds, goal=True
    )
    write_policy_model(model, path, meta)
    return path
