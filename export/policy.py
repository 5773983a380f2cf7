"""Host-side loader of `truss-policy/1` ONNX policies: onnxruntime and numpy only, no torch.

A policy file is self-contained: besides the graph (raw observation -> `logits`, `action`,
`valves`, normalisation inside) its `metadata_props` carry

    format               "truss-policy/1"
    task                 task name, e.g. "forward"
    observation_layout   JSON of `sim.observation.observation_layout` (format truss-obs/2;
                         truss-obs/1, without a goal, is read too)
    observation_size     D, the length of the `obs` input
    goal                 "true" when the policy takes a goal (the layout's `goal` field),
                         else "false"; absent (files written before it) means "false"
    n_channels           C, the number of valves the policy drives
    action_encoding      "discrete-bits": action in 0..2**C-1
    bit_order            bit i of the action integer is channel i (LSB = channel 0)
    control_period_s     seconds each action is held
    episode_seconds      length of the task the policy was trained for
    truss_hash, truss    the truss's hash and its truss/1 JSON
    channel_map_hash, channel_map   the channel map's hash and its truss-channels/1 JSON
    producer             JSON of the versions that produced the file
    graph_sha256         SHA-256 of the serialized graph, so a damaged weight is noticed

`load_policy` checks every one of them and refuses, naming the reason, a file that is not
ONNX or is damaged, is not a truss policy, has another version, or whose parts disagree.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from export.design_files import ChannelMap, channels_from_dict
from sim.jsonio import FileFormatError
from sim.observation import (
    ACTION_ENCODING,
    BIT_ORDER,
    ObservationError,
    build_observation,
    check_layout,
    observation_size,
)
from sim.truss import Truss, truss_from_dict

POLICY_FORMAT = "truss-policy/1"
REQUIRED_KEYS = (
    "format",
    "task",
    "observation_layout",
    "observation_size",
    "n_channels",
    "action_encoding",
    "bit_order",
    "control_period_s",
    "episode_seconds",
    "truss_hash",
    "truss",
    "channel_map_hash",
    "channel_map",
    "producer",
    "graph_sha256",
)
INPUT_NAME = "obs"
OUTPUT_NAMES = ("logits", "action", "valves")
_GRAPH_FIELD = 7  # ModelProto.graph


class PolicyFormatError(FileFormatError):
    """A policy file is unusable; the message says which file and why."""


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        if i >= len(buf):
            raise ValueError("truncated varint")
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


def graph_bytes(model: bytes) -> bytes:
    """Raw bytes of the `graph` field of a serialized ONNX ModelProto (protobuf wire format)."""
    i, found = 0, None
    while i < len(model):
        key, i = _varint(model, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            _, i = _varint(model, i)
        elif wire == 1:
            i += 8
        elif wire == 2:
            n, i = _varint(model, i)
            if i + n > len(model):
                raise ValueError("field runs past the end of the file")
            if field == _GRAPH_FIELD:
                found = model[i : i + n]
            i += n
        elif wire == 5:
            i += 4
        else:
            raise ValueError(f"unknown protobuf wire type {wire}")
    if found is None:
        raise ValueError("no graph in the model")
    return found


def graph_sha256(model: bytes) -> str:
    """SHA-256 (hex) of the serialized graph: what `graph_sha256` in the metadata must equal."""
    return hashlib.sha256(graph_bytes(model)).hexdigest()


def _json(meta: dict[str, str], key: str, where: str) -> Any:
    try:
        return json.loads(meta[key])
    except json.JSONDecodeError as e:
        raise PolicyFormatError(f"{where}: metadata {key!r} is not valid JSON ({e.msg})") from None


def check_metadata(meta: dict[str, str], where: str) -> None:
    """Refuse metadata that is not `truss-policy/1` or misses a key, naming what is wrong."""
    fmt = meta.get("format")
    if fmt is None:
        raise PolicyFormatError(
            f"{where}: not a truss-policy file (its ONNX metadata has no 'format' entry)"
        )
    if fmt != POLICY_FORMAT:
        if fmt.split("/")[0] == POLICY_FORMAT.split("/")[0]:
            raise PolicyFormatError(
                f"{where}: unsupported policy version {fmt!r} (this host reads {POLICY_FORMAT!r})"
            )
        raise PolicyFormatError(f"{where}: not a truss-policy file (format is {fmt!r})")
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise PolicyFormatError(f"{where}: metadata is missing {', '.join(missing)}")


@dataclass(eq=False)
class Policy:
    """A loaded policy: `policy(obs)` gives valve bits; the metadata as typed attributes."""

    path: str
    session: Any
    metadata: dict[str, str]
    truss: Truss
    channel_map: ChannelMap
    task: str
    n_channels: int
    control_period: float
    episode_seconds: float
    observation_layout: dict[str, Any]
    observation_size: int
    goal: bool  # the observation ends with the goal field (`sim.observation`)
    producer: dict[str, Any]

    @property
    def channels(self) -> np.ndarray:
        """Channel of every beam (E,), -1 for passive beams."""
        return self.channel_map.channels

    def run(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """All outputs for observations (B, D) or (D,): logits, action (int64), valves (bool)."""
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        x = x[None] if single else x
        if x.ndim != 2 or x.shape[1] != self.observation_size:
            raise ValueError(
                f"observation: expected (batch, {self.observation_size}), got {np.shape(obs)}"
            )
        res = self.session.run(list(OUTPUT_NAMES), {INPUT_NAME: x})
        out = dict(zip(OUTPUT_NAMES, res, strict=True))
        out["valves"] = out["valves"].astype(bool)
        return {k: v[0] for k, v in out.items()} if single else out

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Valve bits (B, C) bool for observations (B, D), or (C,) for one observation (D,)."""
        return self.run(obs)["valves"]

    def observe(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        valves: np.ndarray,
        progress: np.ndarray,
        start_positions: np.ndarray | None = None,
        goal: np.ndarray | None = None,
    ) -> np.ndarray:
        """The observation vectors this policy expects (`sim.observation.build_observation`;
        `goal` (B, 2) in the start frame, given exactly when the policy takes one)."""
        if (goal is not None) != self.goal:
            need = "takes a goal: give one" if self.goal else "takes no goal"
            raise ObservationError(f"{self.path}: the policy {need}")
        return build_observation(
            self.truss, positions, velocities, valves, progress, start_positions, goal
        )


def load_policy(path: str | os.PathLike) -> Policy:
    """Open and validate a `truss-policy/1` ONNX file (see the module docstring)."""
    import onnxruntime as ort

    where = str(path)
    try:
        blob = Path(path).read_bytes()
    except FileNotFoundError:
        raise PolicyFormatError(f"{where}: file not found") from None
    except OSError as e:
        raise PolicyFormatError(f"{where}: cannot read: {e.strerror}") from None
    try:
        digest = graph_sha256(blob)
        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        session = ort.InferenceSession(blob, opts, providers=["CPUExecutionProvider"])
    except Exception as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise PolicyFormatError(
            f"{where}: corrupted or not an ONNX model (onnxruntime: {first[:200]})"
        ) from None
    meta = dict(session.get_modelmeta().custom_metadata_map)
    check_metadata(meta, where)
    if meta["graph_sha256"] != digest:
        raise PolicyFormatError(
            f"{where}: corrupted: the graph's checksum does not match its metadata "
            f"(file {digest[:12]}..., metadata {meta['graph_sha256'][:12]}...)"
        )
    try:
        truss = truss_from_dict(_json(meta, "truss", where), f"{where}: metadata truss")
    except FileFormatError as e:
        raise PolicyFormatError(str(e)) from None
    if truss.hash != meta["truss_hash"]:
        raise PolicyFormatError(
            f"{where}: the embedded truss has hash {truss.hash}, the metadata says "
            f"{meta['truss_hash']}"
        )
    try:
        cmap = channels_from_dict(
            _json(meta, "channel_map", where), truss, f"{where}: metadata channel_map"
        )
    except FileFormatError as e:
        raise PolicyFormatError(str(e)) from None
    if cmap.hash != meta["channel_map_hash"]:
        raise PolicyFormatError(
            f"{where}: the embedded channel map has hash {cmap.hash}, the metadata says "
            f"{meta['channel_map_hash']}"
        )
    layout = _json(meta, "observation_layout", where)
    try:
        goal = check_layout(layout, truss)
    except ValueError as e:
        raise PolicyFormatError(f"{where}: {e}") from None
    said = meta.get("goal", "false")
    if said not in ("true", "false"):
        raise PolicyFormatError(f"{where}: metadata goal is {said!r}, expected 'true' or 'false'")
    if (said == "true") != goal:
        raise PolicyFormatError(
            f"{where}: metadata goal is {said!r} but the observation layout has "
            f"{'a' if goal else 'no'} goal field"
        )
    with_goal = "with the goal field" if goal else "without a goal field"
    try:
        n_channels = int(meta["n_channels"])
        size = int(meta["observation_size"])
        period = float(meta["control_period_s"])
        seconds = float(meta["episode_seconds"])
    except ValueError as e:
        raise PolicyFormatError(f"{where}: bad number in metadata ({e})") from None
    if n_channels != truss.n_channels:
        raise PolicyFormatError(
            f"{where}: n_channels is {n_channels} but the embedded truss has {truss.n_channels}"
        )
    if size != observation_size(truss, goal):
        raise PolicyFormatError(
            f"{where}: observation_size is {size}, the layout ({with_goal}) has "
            f"{observation_size(truss, goal)}"
        )
    if meta["action_encoding"] != ACTION_ENCODING or meta["bit_order"] != BIT_ORDER:
        raise PolicyFormatError(
            f"{where}: unknown action encoding {meta['action_encoding']!r} / bit order "
            f"{meta['bit_order']!r} (this host knows {ACTION_ENCODING!r}: {BIT_ORDER})"
        )
    if not period > 0 or not seconds > 0:
        raise PolicyFormatError(f"{where}: control period and episode length must be positive")
    inputs = session.get_inputs()
    outputs = [o.name for o in session.get_outputs()]
    if len(inputs) != 1 or inputs[0].name != INPUT_NAME or len(inputs[0].shape) != 2:
        got = [(i.name, i.shape) for i in inputs]
        raise PolicyFormatError(f"{where}: expected one input 'obs' [batch, {size}], got {got}")
    if inputs[0].shape[-1] != size:
        raise PolicyFormatError(
            f"{where}: the model's input 'obs' takes {inputs[0].shape[-1]} values, the "
            f"observation layout ({with_goal}) has {size}"
        )
    if tuple(outputs) != OUTPUT_NAMES:
        raise PolicyFormatError(f"{where}: expected outputs {list(OUTPUT_NAMES)}, got {outputs}")
    return Policy(
        path=where,
        session=session,
        metadata=meta,
        truss=truss,
        channel_map=cmap,
        task=meta["task"],
        n_channels=n_channels,
        control_period=period,
        episode_seconds=seconds,
        observation_layout=layout,
        observation_size=size,
        goal=goal,
        producer=_json(meta, "producer", where),
    )
