"""Training and evaluating a goto policy (`truss-codesign train/evaluate DIR --task goto`):
the warm start that distils the goto expert, the validation that picks the policy kept, and
the held-out evaluation by distance band.

- Warm start (DAgger). The goto expert (`codesign.goto_expert`) is a function of the
  observation, so it can label any state the student reaches, not only its own. Round 0:
  the expert plays `WARM_EPISODES` training episodes (worlds of the training randomisation
  and goals, from their own seed stream); the actor is fitted to its actions
  (`codesign.warm_start.fit_actor_critic`) and the critic to the returns-to-go. Rounds 1 to
  `DAGGER_ROUNDS`: the student (argmax) plays as many new episodes, every state it visits is
  labelled with the expert's action there, and the fit runs again on everything so far. So
  the student learns to recover from its own mistakes, which imitating the expert's own
  episodes alone never shows it. Each round's episodes measure the student as it stands
  (round 0: the expert), which the record keeps.
- Validation (`GotoValidator`): `VALIDATION_EPISODES` episodes in the evaluation's family of
  worlds but another seed, with goals; an agent is better when it reaches more goals, then
  when it reaches them sooner on average. The warm start is candidate zero.
- Evaluation (`goto_evaluation`): the expert and the policy over the same held-out episodes
  (`codesign.goto.held_out_goal_episodes`), reported by distance band.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from codesign.design_folder import Design
from codesign.env import EnvConfig
from codesign.goto import (
    GotoResults,
    GotoVecEnv,
    goal_episodes,
    held_out_goal_episodes,
    play_goto,
)
from codesign.goto_expert import GotoExpert
from codesign.policy_net import Agent
from codesign.ppo import Trainer
from codesign.tasks import Task
from codesign.validation import VALIDATION_EPISODES, VALIDATION_SEED, Validator
from codesign.warm_start import fit_actor_critic
from codesign.worlds import EVAL_SEED, EVALUATION_RANGES, GOAL_EVAL_WORLDS

WARM_EPISODES = 64  # episodes per round of the goto warm start
DAGGER_ROUNDS = 4  # rounds the student plays after the expert's, each labelled by the expert
WARM_ITERATIONS = 1500  # most fit steps per round (it stops once every label is matched)


def agent_controller(agent: Agent) -> Callable[[np.ndarray], np.ndarray]:
    """An agent's argmax actions as a controller: observations (B, D) -> actions (B,)."""

    def act(obs: np.ndarray) -> np.ndarray:
        return agent.act_deterministic(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()

    return act


def returns_to_go(reward: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """Undiscounted returns-to-go (N,) of transitions given in time order within each episode
    (`episode` (N,) their episode index), in the order given."""
    order = np.argsort(episode, kind="stable")
    r = np.asarray(reward, dtype=np.float64)[order]
    e = np.asarray(episode)[order]
    out = np.empty_like(r)
    total = 0.0
    for i in range(len(r) - 1, -1, -1):
        if i == len(r) - 1 or e[i] != e[i + 1]:
            total = 0.0
        total += r[i]
        out[i] = total
    back = np.empty_like(out)
    back[order] = out
    return back


def goto_warm_start(
    trainer: Trainer,
    env: GotoVecEnv,
    design: Design,
    task: Task,
    expert: GotoExpert,
    echo: Callable[[str], None] = lambda line: None,
) -> dict[str, Any]:
    """Distil the expert into the trainer's agent by DAgger (module docstring); returns the
    record of every round: who played, its episodes' success and mean time, and the fit."""
    agent, core = trainer.agent, env.core
    cfg = core.config
    ranges = cfg.ranges if cfg.randomize else None
    seeds = np.random.SeedSequence([trainer.config.seed, 8]).spawn(DAGGER_ROUNDS + 1)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    gs: list[np.ndarray] = []
    rounds = []
    student = agent_controller(agent)
    for k, seq in enumerate(seeds):
        who = "expert" if k == 0 else "student"
        eps = goal_episodes(WARM_EPISODES, int(seq.generate_state(1)[0]), ranges)
        res = play_goto(
            design,
            task,
            cfg,
            eps,
            expert if k == 0 else student,
            slots=env.num_envs,
            label=expert,
            progress=lambda done, n, k=k, who=who: (
                echo(f"warm start: round {k} ({who}), {done}/{n} episodes")
                if done % 16 == 0
                else None
            ),
        )
        tr = res.transitions
        xs.append(tr["obs"])
        ys.append(tr["label"])
        gs.append(returns_to_go(tr["reward"], tr["episode"]))
        agent.observe(torch.as_tensor(tr["obs"]))
        x = torch.as_tensor(np.concatenate(xs))
        y = torch.as_tensor(np.concatenate(ys))
        g = torch.as_tensor(np.concatenate(gs), dtype=torch.float32)
        every = torch.ones(len(y), dtype=torch.bool)
        # a later round starts from a fit that matched most of its data: check it sooner
        fit = fit_actor_critic(agent, x, y, g, every, echo, WARM_ITERATIONS, 300 if k == 0 else 100)
        fit.pop("hit")
        ok = res.success
        row = {
            "round": k,
            "played_by": who,
            "episodes": len(eps),
            "success": float(ok.mean()),
            "mean_time_s": float(res.time_s[ok].mean()) if ok.any() else math.nan,
            "agreed_with_expert": float((tr["action"] == tr["label"]).mean()),
            "transitions": int(len(y)),
            **fit,
        }
        rounds.append(row)
        echo(
            f"warm start: round {k}, {who} reached {row['success']:.0%} of {len(eps)} goals "
            f"(acting as the expert on {row['agreed_with_expert']:.0%} of its steps); the fit "
            f"matches the expert on {fit['accuracy']:.1%} of {len(y)} states"
        )
    return {"expert": "goto", "rounds": rounds, "transitions": rounds[-1]["transitions"]}


def format_goto_warm_start(w: dict) -> str:
    """One line of what the goto warm start did (its record in train_goto.json)."""
    first, last = w["rounds"][0], w["rounds"][-1]
    return (
        f"warm start (goto expert, DAgger): the expert reached {first['success']:.0%} of its "
        f"{first['episodes']} goals; in the last round the student reached {last['success']:.0%}; "
        f"the fit matches the expert on {last['accuracy']:.1%} of {last['transitions']} states"
    )


class GotoValidator(Validator):
    """Validation of a goto run: `VALIDATION_EPISODES` episodes of the evaluation's worlds
    (another seed than evaluate's) with goals; better = more goals reached, then sooner on
    average. Rows: `perturbed` the success fraction, `mean_time_s`, `score` the mean goto
    score (m). No sequence serves a goal, so there is no open-loop candidate zero."""

    def __init__(
        self, design: Design, task: Task, config: EnvConfig, seed: int, path: Path
    ) -> None:
        self.design, self.task, self.path = design, task, path
        self.seed = VALIDATION_SEED + seed
        self.config = config
        self.episodes = goal_episodes(VALIDATION_EPISODES, self.seed, EVALUATION_RANGES)
        self.plan = None
        self.best: dict[str, Any] | None = None

    @staticmethod
    def _key(row: dict[str, Any]) -> tuple[float, float]:
        t = row["mean_time_s"]
        return float(row["perturbed"]), -(t if t == t else math.inf)

    def measure(self, agent: Agent) -> dict[str, Any]:
        res = play_goto(self.design, self.task, self.config, self.episodes, agent_controller(agent))
        ok = res.success
        score = self.task.score(res.measures())
        score = np.where(res.fallen, -self.task.fall_penalty, score)
        return {
            "perturbed": float(ok.mean()),
            "perturbed_std": float(ok.std()),
            "mean_time_s": float(res.time_s[ok].mean()) if ok.any() else math.nan,
            "score": float(score.mean()),
            "meets_nominal": True,
        }


def goto_evaluation(
    design: Design,
    task: Task,
    agent: Agent | None,
    expert: GotoExpert,
    config: EnvConfig,
    episodes: int = GOAL_EVAL_WORLDS,
    seed: int = EVAL_SEED,
) -> dict[str, GotoResults]:
    """The expert and (when given) the policy over the same held-out goto episodes."""
    eps = held_out_goal_episodes(episodes, seed)
    out = {}
    players = [("expert", expert)] + (
        [] if agent is None else [("policy", agent_controller(agent))]
    )
    for name, act in players:
        out[name] = play_goto(design, task, config, eps, act)
    return out
