"""Validation of a training run: which agent `truss-codesign train` keeps (`Validator`).

The GA's sequence itself is candidate zero: `codesign.policy_net.plan_agent` replays it exactly
from every state (a `SequencePrior` on a zero actor head; the same file format, ONNX graph and
host code as any policy), and a trained agent replaces it only when strictly better on the
validation worlds, so a run never ends worse than the sequence it refines. Why the prior is
not added to a trainable actor instead (a residual policy): docs/policies.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from codesign.design_folder import Design, env_config
from codesign.policy_eval import run_episodes
from codesign.policy_net import Agent, SequencePrior, agent_from_specs, agent_specs, plan_agent
from codesign.ppo import Trainer, save_torch
from codesign.tasks import Task
from codesign.worlds import EVALUATION_RANGES
from sim.jsonio import FileFormatError

VALIDATION_EPISODES = 32
VALIDATION_SEED = 7919


class Validator:
    """Deterministic (argmax) validation on fixed worlds, keeping the best agent on disk.

    Worlds: the nominal start and `VALIDATION_EPISODES` perturbed ones drawn like
    `evaluate`'s but from another seed, so the choice is not fitted to the reported table.
    Best = the highest perturbed mean among candidates that do at least as well as the
    open-loop sequence from the nominal start (among all, if none does); a later candidate
    must be strictly better. With a `plan` (the sequence as a `SequencePrior`), the agent
    that replays it exactly (`plan_agent`) is the first candidate, so a run never ends worse
    than the sequence on these worlds.
    """

    def __init__(
        self,
        design: Design,
        task: Task,
        period: float,
        seed: int,
        path: Path,
        plan: SequencePrior | None = None,
    ) -> None:
        self.design, self.task, self.path = design, task, path
        self.seed = VALIDATION_SEED + seed
        self.nominal = env_config(design, task, False, control_period_s=period)
        self.worlds = env_config(
            design, task, True, ranges=EVALUATION_RANGES, control_period_s=period
        )
        open_loop = run_episodes(design, task, env_config(design, task, False), 1, 0, None)[0]
        self.baseline = float(open_loop["objective"][0])
        self.plan = plan
        self.best: dict[str, Any] | None = None

    @staticmethod
    def _key(row: dict[str, Any]) -> tuple[bool, float]:
        return bool(row["meets_nominal"]), float(row["perturbed"])

    def measure(self, agent: Agent) -> dict[str, Any]:
        """The validation figures of `agent`: its objective from the nominal start, its mean
        and spread over the perturbed worlds, whether it does as well as the sequence from
        the nominal start."""
        nominal = run_episodes(self.design, self.task, self.nominal, 1, self.seed, agent)[0]
        worlds = run_episodes(
            self.design, self.task, self.worlds, VALIDATION_EPISODES, self.seed, agent
        )[0]
        obj = np.asarray(worlds["objective"], dtype=np.float64)
        return {
            "nominal": float(nominal["objective"][0]),
            "perturbed": float(obj.mean()),
            "perturbed_std": float(obj.std()),
            "meets_nominal": bool(nominal["objective"][0] >= self.baseline - 1e-9),
        }

    def __call__(self, agent: Agent, update: int, kind: str = "trained") -> dict[str, Any]:
        """Validate `agent`; save it as the best when it is. Returns the validation row."""
        row = {"update": int(update), "kind": kind, **self.measure(agent)}
        if self.best is None or self._key(row) > self._key(self.best):
            save_torch({"row": row, "agent": agent.state_dict(), **agent_specs(agent)}, self.path)
            self.best = row
        return row

    def validate_plan(self, trainer: Trainer) -> dict[str, Any] | None:
        """Validate the sequence itself (candidate zero), when there is a plan."""
        if self.plan is None:
            return None
        cfg = trainer.config
        agent = plan_agent(trainer.obs_dim, self.plan, cfg.hidden_size, cfg.clip_obs)
        return self(agent, 0, "sequence")

    def restore(self) -> None:
        """Take up the best agent saved by an earlier part of this run (the file holds its row,
        so it is the truth even if the run stopped between writes)."""
        if not self.path.is_file():
            raise FileFormatError(f"{self.path}: missing; rerun with --fresh")
        self.best = torch.load(self.path, map_location="cpu", weights_only=True)["row"]

    def best_agent(self, trainer: Trainer) -> Agent:
        """The best validated agent (a fresh module; the trainer's agent is left alone)."""
        saved = torch.load(self.path, map_location="cpu", weights_only=True)
        cfg = trainer.config
        agent = agent_from_specs(
            trainer.obs_dim, trainer.num_actions, cfg.hidden_size, cfg.clip_obs, saved
        )
        agent.load_state_dict(saved["agent"])
        return agent.eval()
