"""Export a trained policy to a self-contained `truss-policy/1` ONNX file (see `export.policy`).

Torch and onnx are imported inside the functions that need them, so importing this module
(and the rest of `export/`) never needs them. The graph maps raw observations `obs`
[batch, D] float32 to `logits` [batch, 2**C], the deterministic `action` [batch] int64
(argmax) and its `valves` [batch, C] bool with bit i of the action = channel i; the
observation normalisation is part of the module that is exported, so it lives inside the
graph.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import warnings
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

from export.design_files import ChannelMap, channels_from_dict
from export.policy import INPUT_NAME, OUTPUT_NAMES, POLICY_FORMAT, graph_sha256
from sim.jsonio import atomic_write_bytes
from sim.observation import ACTION_ENCODING, BIT_ORDER, observation_layout, observation_size
from sim.truss import Truss, truss_to_dict

OPSET = 17


def _version(dist: str) -> str:
    try:
        return importlib_metadata.version(dist)
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def policy_metadata(
    truss: Truss,
    channel_map_doc: dict[str, Any],
    task: str,
    control_period_s: float,
    episode_seconds: float,
    goal: bool = False,
) -> dict[str, str]:
    """The metadata_props of a policy file (every value a string), except `graph_sha256`;
    `goal`: the policy's observation ends with the goal field."""
    cmap: ChannelMap = channels_from_dict(channel_map_doc, truss, "channel map")
    producer = {
        "truss-toolkit": _version("truss-toolkit"),
        "torch": _version("torch"),
        "onnx": _version("onnx"),
        "python": platform.python_version(),
        "opset": OPSET,
    }
    return {
        "format": POLICY_FORMAT,
        "task": task,
        "observation_layout": json.dumps(observation_layout(truss, goal)),
        "observation_size": str(observation_size(truss, goal)),
        "goal": "true" if goal else "false",
        "n_channels": str(truss.n_channels),
        "action_encoding": ACTION_ENCODING,
        "bit_order": BIT_ORDER,
        "control_period_s": repr(float(control_period_s)),
        "episode_seconds": repr(float(episode_seconds)),
        "truss_hash": truss.hash,
        "truss": json.dumps(truss_to_dict(truss)),
        "channel_map_hash": cmap.hash,
        "channel_map": json.dumps(channel_map_doc),
        "producer": json.dumps(producer),
    }


def export_policy(
    actor: Any,
    path: str | os.PathLike,
    truss: Truss,
    channel_map_doc: dict[str, Any],
    task: str,
    control_period_s: float,
    episode_seconds: float,
    goal: bool = False,
) -> dict[str, str]:
    """Write `actor` (a torch module: raw obs (B, D) -> logits (B, 2**C)) as a policy file;
    `goal`: its observation ends with the goal field (D counts it).

    Returns the metadata written (`write_policy_model`).
    """
    import onnx
    import torch

    C, D = truss.n_channels, observation_size(truss, goal)
    meta = policy_metadata(truss, channel_map_doc, task, control_period_s, episode_seconds, goal)

    class PolicyGraph(torch.nn.Module):
        """Raw observations -> logits, argmax action and its valve bits."""

        def __init__(self, actor: torch.nn.Module) -> None:
            super().__init__()
            self.actor = actor
            self.register_buffer("weights", 2 ** torch.arange(C, dtype=torch.int64))

        def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            logits = self.actor(obs)
            action = torch.argmax(logits, dim=-1)
            bits = torch.remainder(
                torch.div(action[:, None], self.weights, rounding_mode="floor"), 2
            )
            return logits, action, bits.to(torch.bool)

    graph = PolicyGraph(actor).eval()
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "policy.onnx"
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # dynamo=False on purpose
            torch.onnx.export(
                graph,
                (torch.zeros(2, D, dtype=torch.float32),),
                str(raw),
                input_names=[INPUT_NAME],
                output_names=list(OUTPUT_NAMES),
                dynamic_axes={INPUT_NAME: {0: "batch"}, **{n: {0: "batch"} for n in OUTPUT_NAMES}},
                opset_version=OPSET,
                dynamo=False,
            )
        model = onnx.load(str(raw))
    model.doc_string = f"truss policy for task {task!r} on truss {truss.name!r} ({truss.hash})"
    return write_policy_model(model, path, meta)


def write_policy_model(model: Any, path: str | os.PathLike, meta: dict[str, str]) -> dict[str, str]:
    """Seal an ONNX ModelProto (input `obs`, outputs `logits`, `action`, `valves`) with the
    metadata `meta` (`policy_metadata`) and its graph's checksum, and write it to `path`.

    Returns the metadata written. The file is checked with `onnx.checker` before it replaces
    `path` (atomically).
    """
    import onnx

    meta = dict(meta)
    model.producer_name = "truss-toolkit"
    model.producer_version = _version("truss-toolkit")
    del model.metadata_props[:]
    meta["graph_sha256"] = graph_sha256(model.SerializeToString())
    onnx.helper.set_model_props(model, meta)
    onnx.checker.check_model(model, full_check=True)
    blob = model.SerializeToString()
    if graph_sha256(blob) != meta["graph_sha256"]:
        raise RuntimeError("the graph serialized differently after adding metadata")
    atomic_write_bytes(path, blob)
    return meta
