"""The warm start of `truss-codesign train`: what PPO starts from on a GA design, and the
sequence-derived modules it trains with (`sequence_prior`, `nominal_anchor`).

- Warm start. Before PPO, the actor is fitted by cross-entropy (label smoothing
  `WARM_LABEL_SMOOTHING`, so it keeps exploring) to an expert's actions on the observations that expert produces, and the
  critic to their returns-to-go. The paper trains RL "on top of" the GA's design; the warm
  start also starts it on top of the GA's sequence, so that a few minutes of CPU refine the
  sequence instead of rediscovering it among 2**C actions per step. `--no-warm-start` turns
  it off.
- Sequence expert (`train --expert sequence`, the default for postures): the GA sequence
  itself, row t at step t whatever the state, with noisy DAgger episodes so that the student
  recovers from strays.
- Rollout expert (`train --expert rollout`, the default for gaits; why: docs/policies.md).
  The student imitates the sequence *paused* where that pays: in `EXPERT_WORLDS` training
  worlds, once per sequence step, a rollout of the rest of the episode decides between the
  sequence's row, holding the current valve state for a step, and holding it for good
  (once the sequence has stopped: one more step of its rows, or holding)
  (`codesign.expert`). That expert knows its world; the student only its observation, so
  it learns what those choices have in common (a turn that is ahead of the sequence's own
  heading pauses or stops; one that is behind it at the sequence's end turns on). Its episodes weigh
  `EXPERT_REPEAT` times the sequence's noisy DAgger episodes, which are kept so that the
  student recovers from strays; the sequence's clean episodes are left out (they would teach
  "never pause").
- Anchor (default with a warm start; `--no-anchor` turns it off). The trained agent carries a
  `NominalAnchor` on the path the sequence takes from the nominal start at the training
  control period (`nominal_anchor`): after the warm start its logits on that path are pinned
  (a step whose warm argmax missed the sequence is corrected), and its actor also reads the
  deviation from that path scaled to its running spread. From the nominal start the agent
  then replays the sequence exactly whatever PPO does, and PPO learns feedback on the
  deviation; the pinning's pull fades with the deviation (`train --anchor-fade`). Without
  an anchor, PPO's policies trade nominal performance for perturbed and the selection, which
  asks for both, refuses them (docs/experiments.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from codesign.design_folder import Design, open_loop_actions
from codesign.env import EnvConfig, TrussBatch, TrussVecEnv
from codesign.expert import ExpertEpisodes, rollout_expert
from codesign.policy_net import NominalAnchor, SequencePrior
from codesign.ppo import Trainer
from codesign.tasks import Task
from export.design_files import Sequence
from sim.observation import observation_layout
from sim.truss import Truss

WARM_CLEAN, WARM_NOISY, WARM_EPSILON = 2, 3, 0.25
WARM_ENVS = 32
"""Envs whose sequence episodes the fit uses (the env plays all of its envs): the full-batch
fit's cost grows with its data, and at 128 envs its 14 592 transitions took over 1 000 steps
of 1 s each under load (docs/experiments.md)."""
EXPERTS = ("sequence", "rollout")
EXPERT_WORLDS = 48  # training worlds the rollout expert plays in the warm start
EXPERT_REPEAT = 2  # weight of the expert's episodes in the fit (the sequence's noisy ones: 1)
EXPERT_MARGIN = 1e-3  # a rollout-expert deviation must gain this fraction of the return scale
WARM_MAX_ITERATIONS = 3000  # full-batch Adam steps; stops early once every argmax is right
# or the share of right argmaxes has not risen over 200 steps (the expert's pauses and the
# noisy sequence's labels may disagree on near-equal states, so 100 % may never come)
WARM_LABEL_SMOOTHING = 0.02
"""The fitted policy's share of the other actions, so PPO's exploration: at 0.1 the sampled
policy's training return was far below its argmax's and the critic fitted to the expert's
returns explained none of it (docs/experiments.md)."""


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
    label_smoothing: float = WARM_LABEL_SMOOTHING,
) -> dict:
    """Fit the actor to an expert and the critic to its returns (module docstring); `echo`
    gets a progress line per expert decision and per 100 fitting steps.

    With `expert="rollout"` the fit's data are the rollout expert's episodes (weighted
    `EXPERT_REPEAT`), the noisy batches below and the nominal episode (module docstring).
    With `expert="sequence"` the expert is the sequence itself: at step t its action is row t
    whatever the state. Data:
    `WARM_CLEAN` batches of the sequence played in `env` (the trainer's own env, so its
    generators move on as training would; the fit keeps the first `WARM_ENVS` envs' episodes
    of each batch), `WARM_NOISY` batches where each env strays with a
    random action with probability `WARM_EPSILON` (labelled with the sequence's action, as
    DAgger would: the warm policy then replays the sequence from states it strays into too),
    and the nominal episode weighted like a batch, so that the warm-started policy replays
    the sequence exactly from the nominal start. The critic is fitted on clean episodes only.
    The fit runs until every fitted state's argmax is its label, or until the share of right
    argmaxes (checked every 100 steps from step 300) has not risen over 200 steps, at most
    `WARM_MAX_ITERATIONS` steps.
    """
    if expert not in EXPERTS:
        raise ValueError(f"expert must be one of {EXPERTS}, got {expert!r}")
    agent, n = trainer.agent, min(env.num_envs, WARM_ENVS)
    acts = open_loop_actions(seq, env.core.n_steps, env.core.period)
    rng = np.random.default_rng(np.random.SeedSequence([trainer.config.seed, 5]))
    xs, ys, gs, clean = [], [], [], []
    out: dict[str, Any] = {"expert": expert}
    obs, _ = env.reset()
    if expert == "rollout":
        ex = _rollout_expert_episodes(design, task, env, seq, trainer.config.seed, echo)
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
        o, g = o[:, :n], g[:, :n]  # the first WARM_ENVS envs' episodes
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
    fit = fit_actor_critic(agent, x, y, g, mask, echo, label_smoothing=label_smoothing)
    hit = fit.pop("hit")
    trainer.next_obs = trainer.observe(obs)
    out.update(
        {
            **fit,
            "nominal_accuracy": float(hit[-len(acts) * n :].float().mean()),
            "transitions": int(len(y)),
        }
    )
    if agent.anchor is not None:
        out["anchor_fixed_steps"] = agent.anchor.pin(agent, acts)
    return out


def fit_actor_critic(
    agent: Any,
    x: torch.Tensor,
    y: torch.Tensor,
    g: torch.Tensor,
    value_mask: torch.Tensor,
    echo: Callable[[str], None] = lambda line: None,
    max_iterations: int = WARM_MAX_ITERATIONS,
    min_iterations: int = 300,
    label_smoothing: float = WARM_LABEL_SMOOTHING,
) -> dict[str, Any]:
    """Fit the actor to labels y (N,) on raw observations x (N, D) by cross-entropy with
    `label_smoothing` (so it keeps exploring) and the critic to returns g (N,) where
    `value_mask`, by full-batch Adam steps; the observation statistics are the agent's as they
    stand. The share of right argmaxes is checked every 100 steps from step `min_iterations`:
    the fit stops when every argmax is its label, or when the share has not risen over 200
    steps (labels that conflict never reach every one), at most `max_iterations` steps.
    Returns the fit's accuracy, loss, iterations and `hit` (N,) bool."""
    xn = agent.obs_norm(x)
    opt = torch.optim.Adam(agent.parameters(), lr=1e-3)
    ce = torch.nn.CrossEntropyLoss(label_smoothing=label_smoothing)
    echo(f"warm start: fitting actor and critic to {len(y)} transitions")
    accuracy: list[float] = []  # every 100 steps from step min_iterations
    for it in range(max_iterations):
        value_loss = ((agent.value(xn[value_mask]) - g[value_mask]) ** 2).mean()
        logits = agent.policy_logits(xn)
        loss = ce(logits, y) + 0.5 * value_loss
        opt.zero_grad()
        loss.backward()
        opt.step()
        if it % 100 == 99:
            echo(f"warm start: fit step {it + 1}/{max_iterations}, loss {loss.item():.4f}")
        if it + 1 >= min_iterations and it % 100 == 99:
            accuracy.append(float((logits.argmax(-1) == y).float().mean()))
            if accuracy[-1] == 1.0 or (len(accuracy) > 2 and accuracy[-1] <= accuracy[-3]):
                break
    with torch.no_grad():
        hit = agent.policy_logits(xn).argmax(-1) == y
    return {
        "accuracy": float(hit.float().mean()),
        "loss": loss.item(),
        "iterations": it + 1,
        "hit": hit,
    }


def _rollout_expert_episodes(
    design: Design,
    task: Task,
    env: TrussVecEnv,
    seq: Sequence,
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
    looped = dataclasses.replace(seq, seconds=core.n_steps * core.period)
    return rollout_expert(
        design.truss,
        design.channel_map.channels,
        task,
        core.config,
        rngs,
        open_loop_actions(looped, core.n_steps, core.period),
        per_row,
        design.channel_map.contraction,
        margin=EXPERT_MARGIN * core.return_scale,
        progress=lambda t, n: echo(
            f"warm start: rollout expert in {worlds} worlds, step {t + 1}/{n}"
        ),
        played=seq.played_steps(core.period),
    )
