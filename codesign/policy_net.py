"""The policy network of a truss: PPO's actor-critic plus what ties it to the GA's sequence.

``Agent`` is ``codesign.ppo.ActorCritic`` with two optional modules, both read from the
observation's episode progress (a feature the normaliser passes through raw):

- A ``SequencePrior`` (an open-loop plan indexed by episode progress) is added to the
  actor's logits; with a zero actor head the agent replays the plan exactly (``plan_agent``).
- A ``NominalAnchor`` pins the policy on one reference path (the plan played from the
  nominal start): there its logits are a fixed table, elsewhere the actor's change since the
  anchor was pinned is added, so training can only change the policy off that path.

A goal-conditioned agent (``goal``, a ``GoalFeatures``) also gives its actor the goal's
direction and distance, computed from the observation's goal field (passed through the
normaliser raw): the expert's choice of gait depends mostly on the goal's bearing and
distance, which are then inputs instead of shapes the network must carve out of two
coordinates.

The modules keep their state in ``state_dict`` and rebuild from JSON-able specs
(``agent_specs`` / ``agent_from_specs``), so a policy file restores the agent's shape before
its weights. ``agent_factory`` hands ``codesign.ppo.Trainer`` an anchored agent.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from codesign.ppo import ActorCritic, AgentFactory, PPOConfig, RunningMeanStd


def plan_step(obs_norm: torch.Tensor, index: int, n: int) -> torch.Tensor:
    """Control step (B,) int64 of observations whose feature ``index`` is the episode progress
    t / n (passed through the normaliser raw): ``round(progress * n)`` clamped to [0, n)."""
    return torch.clamp(torch.round(obs_norm[:, index] * n), 0, n - 1).to(torch.int64)


class SequencePrior(nn.Module):
    """A logit bonus for the actions close to what an open-loop plan does at this point of the
    episode.

    ``actions`` (n,) is the plan, one action per control step; the step is read from one
    observation feature, the episode progress t / n (``index``, passed through the observation
    normaliser unnormalised), as ``round(progress * n)`` clamped to the plan. Actions are
    integers whose bits are valves (bit i = valve i); the bonus of action a is ``weight``
    times the number of valves on which a agrees with the plan's action, so the plan is the
    most probable action and a one-valve change the next most. An agent whose actor head is
    zero and that has this prior IS the plan, from any state (``plan_agent``): the policy a
    trained one must beat. ``weight`` is fixed (a buffer).
    """

    def __init__(self, actions: Any, num_actions: int, index: int, weight: float) -> None:
        super().__init__()
        plan = torch.as_tensor(np.asarray(actions), dtype=torch.int64).reshape(-1)
        n_bits = max(1, int(num_actions - 1).bit_length())
        if num_actions != 2**n_bits:
            raise ValueError(f"SequencePrior: num_actions must be a power of 2, got {num_actions}")
        if len(plan) == 0 or int(plan.min()) < 0 or int(plan.max()) >= num_actions:
            raise ValueError(f"SequencePrior: actions must be in [0, {num_actions}), got {plan}")
        self.index = int(index)
        self.register_buffer("actions", plan)
        bits = (torch.arange(num_actions)[:, None] >> torch.arange(n_bits)) & 1
        self.register_buffer("bits", bits.to(torch.float32))  # (A, C): bit i of action a
        self.register_buffer("weight", torch.tensor(float(weight)))

    def spec(self) -> dict[str, Any]:
        """What rebuilds this module before ``load_state_dict`` (JSON-able)."""
        return {
            "actions": self.actions.tolist(),
            "index": self.index,
            "weight": float(self.weight.detach()),
        }

    @staticmethod
    def from_spec(spec: dict[str, Any] | None, num_actions: int) -> SequencePrior | None:
        if spec is None:
            return None
        return SequencePrior(spec["actions"], num_actions, spec["index"], spec["weight"])

    def forward(self, obs_norm: torch.Tensor) -> torch.Tensor:
        """Bonus logits (B, num_actions) for observations passed through the normaliser."""
        step = plan_step(obs_norm, self.index, self.actions.shape[0])
        planned = self.bits[self.actions[step]].to(obs_norm.dtype)  # (B, C)
        bits = self.bits.to(obs_norm.dtype)
        # disagreements = sum_i |a_i - p_i| = sum_i (a_i + p_i - 2 a_i p_i)
        differ = bits.sum(-1)[None, :] + planned.sum(-1, keepdim=True) - 2 * planned @ bits.T
        return (bits.shape[1] - differ) * self.weight


class NominalAnchor(nn.Module):
    """Pins a policy on a reference path and feeds its actor the deviation from that path.

    ``reference`` (n, D) holds the raw observations of one episode (the open-loop plan played
    from the nominal start), one per control step; the step t of an observation is read from
    its progress feature (``index``) as ``SequencePrior`` does. An agent with an anchor gives
    its actor two inputs side by side: the normalised observation, and the deviation from
    ``reference[t]`` scaled by the running root mean square of the deviations seen in
    training (``observe``; zero stays zero, so the deviation feature is exactly 0 on the path
    and of order 1 where training goes). Without that scaling the deviations of a perturbed
    world (a few mm) are 1/100 of an observation's spread and the actor barely sees them.

    Once ``pin`` has stored the actor's logits on the reference, ``Agent.policy_logits`` is

        actor(x, dev(x)) - actor(norm(reference[t]), 0) + pinned[t]

    which is exactly ``pinned[t]`` on the reference, whatever training later does to the
    actor, and right after pinning equals ``actor(x, dev(x))`` everywhere. So an agent pinned
    after its warm start (whose argmax on the reference is the plan) replays the plan from the
    nominal start, and PPO changes only what it does off that path: feedforward plus learned
    feedback on the deviation. With a ``fade`` width the pinned term is weighted by ``pull``
    (1 on the path, fading with the deviation), so far from the path the policy is the actor
    alone instead of the actor pulled towards the plan by the pinned margin. One thing PPO
    may change on the path: ``pinned[t]`` is multiplied by a learned positive scale per step
    (``log_scale``, 0 at first), which never moves the argmax but lets training sharpen the
    warm start's exploration where it costs (a posture that 10 % random valve states keep
    shaking) instead of living with it. Before ``pin`` nothing is pinned. The state is
    buffers and that one parameter, so it travels in ``state_dict`` and into the ONNX graph
    (Gathers by step). In training the reference is normalised with the statistics of the
    moment while stored observations were normalised with those of their step, so the PPO
    ratio starts within rounding of 1, not exactly at 1 (the statistics move by 1/count per
    observation).
    """

    def __init__(
        self,
        reference: Any,
        num_actions: int,
        index: int,
        eps: float = 1e-8,
        fade: float | None = None,
    ) -> None:
        super().__init__()
        if fade is not None and not fade > 0:
            raise ValueError(f"NominalAnchor: fade must be > 0 or None, got {fade}")
        self.fade = None if fade is None else float(fade)
        ref = torch.as_tensor(np.asarray(reference, dtype=np.float32))
        if ref.ndim != 2 or len(ref) == 0:
            raise ValueError(
                f"NominalAnchor: reference must be (n, D) with n >= 1, got {tuple(ref.shape)}"
            )
        self.index = int(index)
        self.eps = eps
        self.register_buffer("reference", ref)
        self.register_buffer("pinned", torch.zeros(len(ref), int(num_actions)))
        self.log_scale = nn.Parameter(torch.zeros(len(ref)))  # pinned logits' temperature
        self.register_buffer("active", torch.tensor(False))
        self.register_buffer("dev_ms", torch.ones(ref.shape[1], dtype=torch.float64))
        self.register_buffer("dev_count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def observe(self, obs_raw: torch.Tensor) -> None:
        """Merge raw observations' deviations from the reference into the running mean square."""
        x = obs_raw.reshape(-1, self.reference.shape[1])
        dev = (x - self.reference[self.steps(x)]).to(torch.float64)
        total = self.dev_count + len(dev)
        self.dev_ms.copy_((self.dev_ms * self.dev_count + (dev**2).sum(0)) / total)
        self.dev_count.copy_(total)

    def pinned_logits(self, t: torch.Tensor) -> torch.Tensor:
        """The pinned logits of steps t, times their learned positive scale."""
        return self.pinned[t] * torch.exp(self.log_scale[t])[:, None]

    def deviation(self, obs_norm: torch.Tensor, ref_norm: torch.Tensor, norm: RunningMeanStd):
        """The scaled deviation feature of normalised observations from their normalised
        reference rows: (obs - ref) / rms deviation, clipped like the normaliser."""
        obs_std = torch.where(norm.keep, 1.0, torch.sqrt(norm.var + norm.eps))
        scale = (obs_std / torch.sqrt(self.dev_ms + self.eps)).to(obs_norm.dtype)
        return torch.clamp((obs_norm - ref_norm) * scale, -norm.clip, norm.clip)

    def spec(self) -> dict[str, Any]:
        """What rebuilds this module before ``load_state_dict`` (JSON-able)."""
        return {"reference": self.reference.tolist(), "index": self.index, "fade": self.fade}

    @staticmethod
    def from_spec(spec: dict[str, Any] | None, num_actions: int) -> NominalAnchor | None:
        if spec is None:
            return None
        return NominalAnchor(spec["reference"], num_actions, spec["index"], fade=spec.get("fade"))

    def pull(self, dev: torch.Tensor) -> torch.Tensor:
        """How much (B, 1) of the pinning applies at scaled deviations dev (B, D): 1, or with a
        ``fade`` width w, exp(-mean(dev^2) / w^2), which is exactly 1 on the path and fades
        where the deviation is w times its training spread or more."""
        if self.fade is None:
            return torch.ones_like(dev[:, :1])
        return torch.exp(-(dev**2).mean(-1, keepdim=True) / self.fade**2)

    def steps(self, obs_norm: torch.Tensor) -> torch.Tensor:
        return plan_step(obs_norm, self.index, self.reference.shape[0])

    @torch.no_grad()
    def pin(self, agent: Agent, plan: Any = None) -> int:
        """Store the agent's current logits on the reference and switch the anchor on. With a
        ``plan`` (n,) of actions, a step whose argmax is not the plan's gets the plan's logit
        raised to 1 above the row's maximum, so the pinned path follows the plan; returns how
        many steps needed that."""
        self.active.fill_(False)
        logits = agent.policy_logits(agent.obs_norm(self.reference))  # deviation 0: the path
        fixed = 0
        if plan is not None:
            plan = torch.as_tensor(np.asarray(plan), dtype=torch.int64).reshape(-1)
            if plan.shape[0] != logits.shape[0]:
                raise ValueError(
                    f"NominalAnchor.pin: plan has {plan.shape[0]} steps, "
                    f"the reference {logits.shape[0]}"
                )
            wrong = torch.nonzero(logits.argmax(-1) != plan).reshape(-1)
            logits[wrong, plan[wrong]] = logits[wrong].max(-1).values + 1.0
            fixed = int(len(wrong))
        self.pinned.copy_(logits)
        self.active.fill_(True)
        return fixed


class GoalFeatures(nn.Module):
    """The goal's unit direction and distance (B, 3) from the observation's goal field
    (``index``, the forward coordinate, and ``index + 1``, metres in the body frame, passed
    through the normaliser raw). A goal at the body centre has direction (0, 0)."""

    def __init__(self, index: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.index = int(index)
        self.eps = eps

    def spec(self) -> dict[str, Any]:
        """What rebuilds this module (JSON-able)."""
        return {"index": self.index}

    @staticmethod
    def from_spec(spec: dict[str, Any] | None) -> GoalFeatures | None:
        return None if spec is None else GoalFeatures(spec["index"])

    def forward(self, obs_norm: torch.Tensor) -> torch.Tensor:
        g = obs_norm[:, self.index : self.index + 2]
        dist = torch.sqrt((g * g).sum(-1, keepdim=True) + self.eps * self.eps)
        return torch.cat([g / dist, dist], -1)


class Agent(ActorCritic):
    """``ActorCritic`` with, optionally, a ``SequencePrior`` added to the actor's logits and a
    ``NominalAnchor`` that pins them on a reference path and widens the actor's input with the
    deviation from that path.

    Methods taking ``obs_raw`` normalise inside; methods taking ``obs_norm`` expect observations
    already passed through ``obs_norm`` (what the rollout buffer stores).
    """

    def __init__(
        self,
        obs_dim: int,
        num_actions: int,
        hidden_size: int = 64,
        clip_obs: float = 10.0,
        generator: torch.Generator | None = None,
        prior: SequencePrior | None = None,
        anchor: NominalAnchor | None = None,
        goal: GoalFeatures | None = None,
    ) -> None:
        raw = {m.index % obs_dim for m in (prior, anchor) if m is not None}
        if goal is not None:
            raw |= {goal.index % obs_dim, (goal.index + 1) % obs_dim}
        actor_inputs = obs_dim if anchor is None else 2 * obs_dim  # + the deviation feature
        actor_inputs += 0 if goal is None else 3  # + the goal's direction and distance
        super().__init__(
            obs_dim, num_actions, hidden_size, clip_obs, generator, tuple(sorted(raw)), actor_inputs
        )
        self.prior = prior
        self.anchor = anchor
        self.goal = goal

    @torch.no_grad()
    def observe(self, obs_raw: torch.Tensor) -> None:
        """Merge raw observations into the running statistics (normaliser, and the anchor's
        deviations)."""
        super().observe(obs_raw)
        if self.anchor is not None:
            self.anchor.observe(obs_raw)

    def _with_goal(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """The actor's input: `parts` side by side (the first a normalised observation), and
        the goal features of that observation when the agent has them."""
        if self.goal is not None:
            parts = [*parts, self.goal(parts[0])]
        return parts[0] if len(parts) == 1 else torch.cat(parts, -1)

    def policy_logits(self, obs_norm: torch.Tensor) -> torch.Tensor:
        """Action logits (B, n) of normalised observations: the actor's (anchored on the
        reference path when there is an active ``NominalAnchor``), plus the prior's."""
        anchor = self.anchor
        if anchor is None:
            logits = self.actor(self._with_goal([obs_norm]))
        else:
            t = anchor.steps(obs_norm)
            path = self.obs_norm(anchor.reference)  # the n reference rows, then gathered by step
            ref = path[t]
            dev = anchor.deviation(obs_norm, ref, self.obs_norm)
            logits = self.actor(self._with_goal([obs_norm, dev]))
            on_path = self.actor(self._with_goal([path, torch.zeros_like(path)]))[t]
            on = anchor.active.to(logits.dtype) * anchor.pull(dev)  # tensors: the trace keeps them
            logits = (logits - on * on_path) + on * anchor.pinned_logits(t)  # exact on the path
        if self.prior is not None:
            logits = logits + self.prior(obs_norm)
        return logits


def plan_agent(
    obs_dim: int, prior: SequencePrior, hidden_size: int = 64, clip_obs: float = 10.0
) -> Agent:
    """An agent that replays the prior's plan from any state: its actor head is zero, so its
    logits are the prior's bonus alone."""
    agent = Agent(obs_dim, int(prior.bits.shape[0]), hidden_size, clip_obs, prior=prior)
    with torch.no_grad():
        agent.actor[-1].weight.zero_()
        agent.actor[-1].bias.zero_()
    return agent.eval()


def agent_specs(agent: Agent) -> dict[str, Any]:
    """The specs of an agent's prior, anchor and goal features (None when absent): with
    ``agent_from_specs``, what rebuilds its shape before ``load_state_dict``."""
    return {
        name: None if m is None else m.spec()
        for name, m in (("prior", agent.prior), ("anchor", agent.anchor), ("goal", agent.goal))
    }


def agent_from_specs(
    obs_dim: int, num_actions: int, hidden_size: int, clip_obs: float, specs: dict[str, Any]
) -> Agent:
    """An untrained agent of this shape with the prior and anchor of ``agent_specs``."""
    return Agent(
        obs_dim,
        num_actions,
        hidden_size,
        clip_obs,
        prior=SequencePrior.from_spec(specs.get("prior"), num_actions),
        anchor=NominalAnchor.from_spec(specs.get("anchor"), num_actions),
        goal=GoalFeatures.from_spec(specs.get("goal")),
    )


def agent_factory(
    anchor: NominalAnchor | None = None, goal: GoalFeatures | None = None
) -> AgentFactory:
    """What ``codesign.ppo.Trainer`` builds its agent with: an ``Agent`` of the config's width
    and observation clip carrying ``anchor`` and ``goal`` (no prior: PPO trains the actor
    alone)."""

    def make(
        obs_dim: int, num_actions: int, config: PPOConfig, generator: torch.Generator
    ) -> Agent:
        return Agent(
            obs_dim,
            num_actions,
            config.hidden_size,
            config.clip_obs,
            generator,
            anchor=anchor,
            goal=goal,
        )

    return make
