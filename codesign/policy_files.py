"""Policy files: the chosen agent of a `truss-codesign train` run and what it was trained for,
as one torch file (`POLICY_TORCH_FORMAT`) that `evaluate` and `export` read back."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch

from codesign.design_folder import Design
from codesign.env import EnvConfig
from codesign.policy_net import Agent, agent_from_specs, agent_specs
from codesign.ppo import Trainer, save_torch
from codesign.tasks import Task
from sim.jsonio import FileFormatError

POLICY_TORCH_FORMAT = "truss-policy-torch/1"


def save_policy(
    path: Path,
    agent: Agent,
    trainer: Trainer,
    design: Design,
    task: Task,
    cfg: EnvConfig,
    extra: dict,
) -> None:
    """Write the chosen agent and what it was trained for (torch file, atomically)."""
    save_torch(
        {
            "format": POLICY_TORCH_FORMAT,
            "agent": agent.state_dict(),
            "obs_dim": trainer.obs_dim,
            "num_actions": trainer.num_actions,
            "hidden_size": trainer.config.hidden_size,
            "clip_obs": trainer.config.clip_obs,
            **agent_specs(agent),
            "task": task.name,
            "truss_hash": design.truss.hash,
            "channel_map": design.channel_doc,
            "control_period_s": cfg.control_period_s,
            "episode_seconds": cfg.episode_seconds,
            "ppo_config": dataclasses.asdict(trainer.config),
            "env_config": json.loads(json.dumps(dataclasses.asdict(cfg))),
            "extra": extra,
        },
        path,
    )


def load_policy_file(path: Path, design: Design, task: str) -> tuple[Agent, dict]:
    """Read a policy written by `save_policy`, refusing one for another truss or task."""
    if not path.is_file():
        raise FileFormatError(f"{path}: no trained policy (run `truss-codesign train` first)")
    d = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(d, dict) or d.get("format") != POLICY_TORCH_FORMAT:
        raise FileFormatError(f"{path}: not a {POLICY_TORCH_FORMAT} file")
    if d["truss_hash"] != design.truss.hash:
        raise FileFormatError(f"{path}: trained for another truss (hash {d['truss_hash']})")
    if d["task"] != task:
        raise FileFormatError(f"{path}: trained for task {d['task']!r}, not {task!r}")
    agent = agent_from_specs(d["obs_dim"], d["num_actions"], d["hidden_size"], d["clip_obs"], d)
    agent.load_state_dict(d["agent"])
    agent.eval()
    return agent, d
