"""Closed-loop training on a GA design: design folders, PPO defaults, behaviour-cloning warm
start, policy files and batched evaluation of policies and open-loop sequences.

Choices the paper leaves open, written down here:

- Control period = the GA sequence's step duration (3 s on the table), so the open-loop
  sequence is one particular policy of the same env: action t = its row t (looped).
- Warm start. Before PPO, the actor is fitted by cross-entropy (label smoothing 0.1, so it
  keeps exploring) to the GA sequence's actions on the observations that sequence produces,
  and the critic to their returns-to-go. The paper trains RL "on top of" the GA's design; we
  also start it on top of the GA's sequence, so that a few minutes of CPU refine the sequence
  instead of rediscovering it among 2**C actions per step. `--no-warm-start` turns it off.
- Rollout expert (`train --expert`; the default for gaits, whose PPO never moved off the
  sequence). The warm start of a gait imitates the sequence *paused* where that pays: in
  `EXPERT_WORLDS` training worlds, once per sequence step, a rollout of the rest of the
  episode decides between the sequence's row and holding the current valve state
  (`codesign.expert`). That expert knows its world; the student only its
  observation, so it learns what the pauses have in common (a turn that is ahead of the
  sequence's own heading pauses). Its episodes weigh `EXPERT_REPEAT` times the sequence's
  noisy DAgger episodes, which are kept so that the student recovers from strays; the
  sequence's clean episodes are left out (they would teach "never pause"). Postures keep the
  sequence as expert: their PPO already beats it.
- Anchor (default with a warm start; `--no-anchor` turns it off). The trained agent carries a
  `NominalAnchor` on the path the sequence takes from the nominal start at the training
  control period (`nominal_anchor`): after the warm start its logits on that path are pinned
  (a step whose warm argmax missed the sequence is corrected), and its actor also reads the
  deviation from that path scaled to its running spread. From the nominal start the agent
  then replays the sequence exactly whatever PPO does, and PPO learns feedback on the
  deviation; the pinning's pull fades with the deviation (`train --anchor-fade`). Without
  an anchor, PPO's policies trade nominal performance for perturbed and the selection, which
  asks for both, refuses them (docs/experiments.md).
- The sequence itself is candidate zero. `plan_agent` builds a network that replays the
  GA's sequence exactly from every state (a `SequencePrior` on a zero actor head; the same
  file format, ONNX graph and host code as any policy). Validation keeps it unless a trained
  agent does strictly better on the validation worlds, so a run never ends worse than the
  sequence it refines. (A residual policy, the prior added to a trainable actor, was tried:
  in 10-30 updates PPO never moved its argmax off the sequence, docs/policies.md.)
- The simulator runs in float32 for training and evaluation, like the GA's fitness.
- A finished run is evaluated deterministically (argmax), as the exported policy acts.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from codesign.env import EnvConfig, TrussBatch, TrussVecEnv
from codesign.expert import ExpertEpisodes, rollout_expert
from codesign.ppo import (
    Agent,
    NominalAnchor,
    PPOConfig,
    SequencePrior,
    Trainer,
    agent_from_specs,
    agent_specs,
    plan_agent,
    save_torch,
)
from codesign.tasks import Task, fell
from codesign.worlds import EVALUATION_RANGES
from export.design_files import ChannelMap, Sequence, load_design_channels, load_sequences
from sim.jsonio import FileFormatError
from sim.observation import encode_valves, observation_layout
from sim.truss import Truss

POLICY_TORCH_FORMAT = "truss-policy-torch/1"
EVAL_EPISODES = 50
EVAL_SEED = 2026
VALIDATION_EPISODES = 32
VALIDATION_SEED = 7919


@dataclass
class Design:
    """A GA result folder: truss, channel map (and its JSON document) and sequences."""

    folder: Path
    truss: Truss
    channel_map: ChannelMap
    channel_doc: dict[str, Any]
    sequences: dict[str, Sequence]

    def sequence(self, task: str) -> Sequence:
        """The open-loop sequence of `task`, with an error listing the ones the folder has."""
        if task not in self.sequences:
            raise ValueError(
                f"{self.folder / 'sequences.json'} has no sequence for task {task!r} "
                f"(has: {', '.join(self.sequences)})"
            )
        return self.sequences[task]


def load_design(folder: str | Path, truss_path: str | None = None) -> Design:
    """Read DIR/channels.json and DIR/sequences.json, validated against their truss: DIR's
    truss.json unless `truss_path` overrides it (`export.design_files.find_truss`)."""
    folder = Path(folder)
    truss, cmap, doc = load_design_channels(folder, truss_path)
    seqs = load_sequences(folder / "sequences.json", truss, cmap)
    return Design(folder, truss, cmap, doc, seqs)


def env_config(design: Design, task: Task, randomize: bool, **overrides: Any) -> EnvConfig:
    """The env of a design's task: control period = the sequence's step, float32 physics."""
    seq = design.sequence(task.name)
    base = dict(
        control_period_s=seq.step_seconds,
        episode_seconds=task.seconds,
        randomize=randomize,
        dtype="float32",
    )
    return EnvConfig(**{**base, **overrides})


def open_loop_actions(seq: Sequence, n_steps: int, period: float | None = None) -> np.ndarray:
    """Action integers (n_steps,) that replay the sequence, looping its rows, at a control
    period that divides the sequence's step (default: the step itself)."""
    period = period or seq.step_seconds
    per_row = seq.step_seconds / period
    if abs(per_row - round(per_row)) > 1e-9 or round(per_row) < 1:
        raise ValueError(
            f"control period {period:g} s does not divide the sequence step {seq.step_seconds:g} s"
        )
    rows = (np.arange(n_steps) // round(per_row)) % len(seq.pattern)
    return encode_valves(seq.pattern[rows])


def default_ppo_config(task: Task, num_updates: int, seed: int, n_steps: int) -> PPOConfig:
    """PPO settings for a truss task: 32 envs, two episodes per env per update."""
    num_envs = 32
    num_steps = 2 * n_steps
    return PPOConfig(
        seed=seed,
        total_timesteps=num_updates * num_envs * num_steps,
        learning_rate=3e-4,
        num_envs=num_envs,
        num_steps=num_steps,
        gamma=0.99,
        gae_lambda=0.95,
        num_minibatches=4,
        update_epochs=4,
        ent_coef=0.01,
        hidden_size=64,
    )


WARM_CLEAN, WARM_NOISY, WARM_EPSILON = 2, 3, 0.25
EXPERTS = ("sequence", "rollout")
EXPERT_WORLDS = 48  # training worlds the rollout expert plays in the warm start
EXPERT_REPEAT = 2  # weight of the expert's episodes in the fit (the sequence's noisy ones: 1)
EXPERT_MARGIN = 1e-3  # a rollout-expert deviation must gain this fraction of the return scale
WARM_MAX_ITERATIONS = 3000  # full-batch Adam steps; stops early once every argmax is right


def progress_index(truss: Truss) -> int:
    """Offset of the observation's `progress` feature (sim.observation layout)."""
    (field,) = [f for f in observation_layout(truss)["fields"] if f["name"] == "progress"]
    return int(field["offset"])


def sequence_prior(design: Design, task: Task, n_steps: int, period: float) -> SequencePrior:
    """The GA sequence of `task` as a `SequencePrior` for an env of n_steps control periods."""
    acts = open_loop_actions(design.sequence(task.name), n_steps, period)
    return SequencePrior(acts, 2**design.truss.n_channels, progress_index(design.truss), 1.0)


def _play_sequence(
    step,
    obs: np.ndarray,
    acts: np.ndarray,
    rng: np.random.Generator | None = None,
    epsilon: float = 0.0,
    num_actions: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Play one episode of the open-loop actions, each env taking a random action instead with
    probability `epsilon`: observations (T, N, D), returns-to-go (T, N) and the observation
    returned by the last step."""
    ep_obs, ep_rew = [], []
    n = len(obs)
    for a in acts:
        ep_obs.append(obs)
        act = np.full(n, a)
        if rng is not None and epsilon > 0:
            swap = rng.random(n) < epsilon
            act[swap] = rng.integers(0, num_actions, swap.sum())
        obs, rew = step(act)[:2]
        ep_rew.append(rew)
    return np.stack(ep_obs), np.cumsum(np.stack(ep_rew)[::-1], axis=0)[::-1], obs


def nominal_episode(
    design: Design, task: Task, cfg: EnvConfig, acts: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The open-loop actions played from the nominal start in `cfg`'s world without
    randomisation, in one simulator of one env (as `run_episodes` plays a nominal episode):
    observations (T, 1, D) before each action and returns-to-go (T, 1)."""
    nominal = TrussBatch(
        design.truss,
        design.channel_map.channels,
        task,
        dataclasses.replace(cfg, randomize=False),
        1,
        design.channel_map.contraction,
    )
    start = nominal.reset([np.random.default_rng(0)])
    return _play_sequence(lambda a: nominal.step(a)[:2], start, acts)[:2]


def nominal_anchor(
    design: Design,
    task: Task,
    cfg: EnvConfig,
    n_steps: int,
    period: float,
    fade: float | None = None,
) -> NominalAnchor:
    """An (unpinned) `NominalAnchor` on the path of the task's sequence from the nominal start
    of `cfg`'s world, for an env of n_steps control periods."""
    acts = open_loop_actions(design.sequence(task.name), n_steps, period)
    obs, _ = nominal_episode(design, task, cfg, acts)
    return NominalAnchor(
        obs[:, 0], 2**design.truss.n_channels, progress_index(design.truss), fade=fade
    )


def warm_start(
    trainer: Trainer,
    env: TrussVecEnv,
    seq: Sequence,
    design: Design,
    task: Task,
    expert: str = "sequence",
    echo: Callable[[str], None] = lambda line: None,
) -> dict:
    """Fit the actor to an expert and the critic to its returns (module docstring); `echo`
    gets a progress line per expert decision and per 100 fitting steps.

    With `expert="rollout"` the fit's data are the rollout expert's episodes (weighted
    `EXPERT_REPEAT`), the noisy batches below and the nominal episode (module docstring).
    With `expert="sequence"` the expert is the sequence itself: at step t its action is row t
    whatever the state. Data:
    `WARM_CLEAN` batches of the sequence played in `env` (the trainer's own env, so its
    generators move on as training would), `WARM_NOISY` batches where each env strays with a
    random action with probability `WARM_EPSILON` (labelled with the sequence's action, as
    DAgger would: the warm policy then replays the sequence from states it strays into too),
    and the nominal episode weighted like a batch, so that the warm-started policy replays
    the sequence exactly from the nominal start. The critic is fitted on clean episodes only.
    The fit runs until every fitted state's argmax is the sequence's action (at most
    `WARM_MAX_ITERATIONS` steps).
    """
    if expert not in EXPERTS:
        raise ValueError(f"expert must be one of {EXPERTS}, got {expert!r}")
    agent, n = trainer.agent, env.num_envs
    acts = open_loop_actions(seq, env.core.n_steps, env.core.period)
    rng = np.random.default_rng(np.random.SeedSequence([trainer.config.seed, 5]))
    xs, ys, gs, clean = [], [], [], []
    out: dict[str, Any] = {"expert": expert}
    obs, _ = env.reset()
    if expert == "rollout":
        ex = _rollout_expert_episodes(design, task, env, seq, acts, trainer.config.seed, echo)
        r = EXPERT_REPEAT
        xs.append(np.repeat(ex.obs.reshape(-1, ex.obs.shape[-1]), r, axis=0))
        ys.append(np.repeat(ex.actions.reshape(-1), r))
        gs.append(np.repeat(ex.returns_to_go.reshape(-1), r))
        clean.append(np.ones(ex.actions.size * r, dtype=bool))
        out["rollout_expert"] = {
            "worlds": int(ex.actions.shape[1]),
            "deviations": ex.deviations,
            "objective": float(ex.objective.mean()),
            "sequence_objective": float(ex.sequence_objective.mean()),
        }
    for k in range(0 if expert == "sequence" else WARM_CLEAN, WARM_CLEAN + WARM_NOISY):
        eps = 0.0 if k < WARM_CLEAN else WARM_EPSILON
        step = lambda a: env.step(a)[:2]  # noqa: E731
        o, g, obs = _play_sequence(step, obs, acts, rng, eps, trainer.num_actions)  # autoreset
        xs.append(o.reshape(-1, o.shape[-1]))
        ys.append(np.repeat(acts, n))
        gs.append(g.reshape(-1))
        clean.append(np.full(g.size, eps == 0.0))
    o, g = nominal_episode(design, task, env.core.config, acts)
    xs.append(np.repeat(o.reshape(-1, o.shape[-1]), n, axis=0))
    ys.append(np.repeat(acts, n))
    gs.append(np.repeat(g.reshape(-1), n))
    clean.append(np.ones(len(acts) * n, dtype=bool))
    x = torch.as_tensor(np.concatenate(xs))
    y = torch.as_tensor(np.concatenate(ys))
    g = torch.as_tensor(np.concatenate(gs), dtype=torch.float32)
    mask = torch.as_tensor(np.concatenate(clean))
    agent.observe(x)
    xn = agent.obs_norm(x)
    opt = torch.optim.Adam(agent.parameters(), lr=1e-3)
    ce = torch.nn.CrossEntropyLoss(label_smoothing=0.1)
    echo(f"warm start: fitting actor and critic to {len(y)} transitions")
    for it in range(WARM_MAX_ITERATIONS):
        value_loss = ((agent.value(xn[mask]) - g[mask]) ** 2).mean()
        logits = agent.policy_logits(xn)
        loss = ce(logits, y) + 0.5 * value_loss
        opt.zero_grad()
        loss.backward()
        opt.step()
        if it % 100 == 99:
            echo(f"warm start: fit step {it + 1}/{WARM_MAX_ITERATIONS}, loss {loss.item():.4f}")
        if it >= 299 and it % 100 == 99 and bool((logits.argmax(-1) == y).all()):
            break
    with torch.no_grad():
        hit = agent.policy_logits(xn).argmax(-1) == y
    trainer.next_obs = trainer._observe(obs)
    out.update(
        {
            "accuracy": float(hit.float().mean()),
            "nominal_accuracy": float(hit[-len(acts) * n :].float().mean()),
            "loss": loss.item(),
            "transitions": int(len(y)),
            "iterations": it + 1,
        }
    )
    if agent.anchor is not None:
        out["anchor_fixed_steps"] = agent.anchor.pin(agent, acts)
    return out


def _rollout_expert_episodes(
    design: Design,
    task: Task,
    env: TrussVecEnv,
    seq: Sequence,
    acts: np.ndarray,
    seed: int,
    echo: Callable[[str], None] = lambda line: None,
) -> ExpertEpisodes:
    """The rollout expert (`codesign.expert`) in `EXPERT_WORLDS` training worlds of `env`'s
    config (one, the nominal world, without randomisation), drawn from their own seed stream,
    deciding once per sequence step."""
    core = env.core
    per_row = max(1, round(seq.step_seconds / core.period))
    worlds = EXPERT_WORLDS if core.config.randomize else 1
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([seed, 6]).spawn(worlds)]
    return rollout_expert(
        design.truss,
        design.channel_map.channels,
        task,
        core.config,
        rngs,
        acts,
        per_row,
        design.channel_map.contraction,
        margin=EXPERT_MARGIN * core.return_scale,
        progress=lambda t, n: echo(
            f"warm start: rollout expert in {worlds} worlds, step {t + 1}/{n}"
        ),
    )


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

    def __call__(self, agent: Agent, update: int, kind: str = "trained") -> dict[str, Any]:
        """Validate `agent`; save it as the best when it is. Returns the validation row."""
        nominal = run_episodes(self.design, self.task, self.nominal, 1, self.seed, agent)[0]
        worlds = run_episodes(
            self.design, self.task, self.worlds, VALIDATION_EPISODES, self.seed, agent
        )[0]
        obj = np.asarray(worlds["objective"], dtype=np.float64)
        row = {
            "update": int(update),
            "kind": kind,
            "nominal": float(nominal["objective"][0]),
            "perturbed": float(obj.mean()),
            "perturbed_std": float(obj.std()),
            "meets_nominal": bool(nominal["objective"][0] >= self.baseline - 1e-9),
        }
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


def run_episodes(
    design: Design,
    task: Task,
    cfg: EnvConfig,
    num: int,
    seed: int,
    policy: Agent | None,
    record_every_s: float | None = None,
) -> tuple[dict[str, np.ndarray], TrussBatch]:
    """Play `num` episodes in ONE batched simulator: the policy's argmax actions, or the
    open-loop sequence when `policy` is None. Returns the task's measures (num,) and the core
    (its trajectory, draws and fine frames)."""
    core = TrussBatch(
        design.truss,
        design.channel_map.channels,
        task,
        cfg,
        num,
        design.channel_map.contraction,
        record_every_s=record_every_s,
    )
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(num)]
    obs = core.reset(rngs)
    acts = open_loop_actions(design.sequence(task.name), core.n_steps, core.period)
    done = False
    while not done:
        if policy is None:
            a = np.full(num, acts[core.t])
        else:
            a = policy.act_deterministic(torch.as_tensor(obs)).numpy()
        obs, _, done = core.step(a)
    traj = core.trajectory()
    m = task.measure(design.truss, traj)
    m["objective"] = task.objective(design.truss, traj)
    return m, core


HEADLINE = {
    "forward": ("forward_m", "max_abs_heading_deg"),
    "turn_left": ("heading_deg", "turn_error_deg"),
    "lower": ("held_drop_m", "max_tilt_deg"),
    "tilt": ("tilt_deg", "tilt_error_deg"),
}


def evaluation(
    design: Design,
    task: Task,
    policy: Agent,
    control_period_s: float,
    episodes: int = EVAL_EPISODES,
    seed: int = EVAL_SEED,
) -> dict[str, dict[str, np.ndarray]]:
    """Measures of open-loop and policy, nominal (1 episode) and perturbed (`episodes` in one
    batch, the same worlds for both: random yaw and offset, friction +-30 %, speed +-20 %).
    The open-loop sequence is played at its own step, the policy at its control period."""
    out = {}
    for who, pol, period in (("open-loop", None, None), ("policy", policy, control_period_s)):
        extra = {} if period is None else {"control_period_s": period}
        nominal = env_config(design, task, randomize=False, **extra)
        perturbed = env_config(design, task, randomize=True, ranges=EVALUATION_RANGES, **extra)
        out[f"{who} nominal"] = run_episodes(design, task, nominal, 1, seed, pol)[0]
        out[f"{who} perturbed"] = run_episodes(design, task, perturbed, episodes, seed, pol)[0]
    return out


def format_table(task: Task, results: dict[str, dict[str, np.ndarray]], episodes: int) -> str:
    """One text table: rows = measures, columns = open-loop / policy, nominal / perturbed."""
    units = {
        "forward_m": "m",
        "heading_deg": "deg",
        "turn_error_deg": "deg",
        "held_drop_m": "m",
        "tilt_deg": "deg",
        "tilt_error_deg": "deg",
        "max_abs_heading_deg": "deg",
        "max_tilt_deg": "deg",
    }
    rows = [("objective", task.units), *((k, units[k]) for k in HEADLINE.get(task.name, ()))]
    cols = ["open-loop nominal", "policy nominal", "open-loop perturbed", "policy perturbed"]
    head = f"{'measure':<26}" + "".join(f"{c:>22}" for c in cols)
    lines = [
        f"task {task.name}: {task.description}",
        f"perturbed = {episodes} starts/worlds: random yaw and offset, friction +-30 %, "
        "actuator speed +-20 %; mean +- std",
        head,
        "-" * len(head),
    ]
    for key, unit in rows:
        cells = []
        for c in cols:
            v = np.asarray(results[c][key], dtype=np.float64)
            if "nominal" in c:
                fall = key == "objective" and bool(fell(task.name, v[0]))
                cells.append("fell" if fall else f"{v[0]:.4g}")  # a fall's penalty is no score
            else:
                cells.append(f"{v.mean():.4g} +- {v.std():.3g}")
        lines.append(f"{key + ' (' + unit + ')':<26}" + "".join(f"{x:>22}" for x in cells))
    fallen = [int(np.asarray(results[c]["fallen"]).sum()) for c in cols]
    lines.append(f"{'fallen (count)':<26}" + "".join(f"{x:>22}" for x in fallen))
    return "\n".join(lines)


def mean_or_nan(x: np.ndarray) -> float:
    """Mean of a possibly empty array (nan when empty)."""
    return float(np.mean(x)) if len(x) else math.nan
