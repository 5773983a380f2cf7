"""Proximal Policy Optimisation for discrete actions, in one file in the spirit of CleanRL's ppo.py.

Read it top to bottom: the run's settings (``PPOConfig``), the agent the trainer drives (the
``PPOAgent`` interface and ``ActorCritic``, the default two-MLP agent), generalised advantage
estimation (``compute_gae``), what an update measured (``UpdateStats``), and ``Trainer``, whose
``train_one_update`` is the algorithm: collect a rollout, compute advantages, optimise the
clipped surrogate. Checkpointing and generator plumbing come last.

Torch on the CPU. The environment side is the ``VecEnv`` protocol of ``codesign.vecenv`` (same-step
autoreset, final observations in ``info["final_obs"]``). Choices this file makes, beyond CleanRL:

- Observations are normalised by running mean/var buffers inside the agent. They are updated
  with every observation as it arrives from the env (like Gymnasium's ``NormalizeObservation``
  wrapper) and the rollout stores the normalised observation used for acting, so the probability
  ratio starts at exactly 1 in every update. ``ActorCritic.actor_with_norm`` maps raw
  observations to logits, so its ONNX export carries the normalisation.
- The trainer builds its agent through a factory (``AgentFactory``) so that another
  architecture (extra inputs, logit terms of its own) plugs in without this file knowing it;
  the default is ``ActorCritic``.
- Time-limit truncation is not termination: a truncated step is bootstrapped with
  ``gamma * V(final_obs)``, the critic's value of the episode's real last observation (taken from
  ``info["final_obs"]``, normalised with the stats at that moment), and the advantage recursion is
  cut there because the next stored observation belongs to a new episode.
- All randomness comes from ``PPOConfig.seed`` through explicit generators (weight init, action
  sampling, minibatch shuffling, env reset seeds); no global RNG is seeded.
  ``torch.set_num_threads(config.torch_threads)`` is process-wide and is set by ``Trainer``.
- Checkpoints hold the agent, optimizer, generator states, counters, the pending observation and
  the env's state (when it is a ``StatefulVecEnv``), so ``save`` / ``load`` / ``train`` continues
  exactly as an uninterrupted run would.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from codesign.vecenv import StatefulVecEnv, VecEnv
from sim.jsonio import atomic_write_bytes

CHECKPOINT_FORMAT = "truss-ppo-checkpoint/1"


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of a PPO run; defaults follow CleanRL's ppo.py."""

    seed: int = 1
    """Root seed; weight init, action sampling, minibatch order and env seeds derive from it."""
    torch_threads: int = 1
    """Threads for torch's CPU kernels (``torch.set_num_threads``, process-wide)."""
    total_timesteps: int = 500_000
    """Env steps over which the learning rate anneals; bounds the number of updates."""
    learning_rate: float = 2.5e-4
    """Adam step size at the first update."""
    anneal_lr: bool = True
    """Decay the learning rate linearly to zero over ``total_timesteps``."""
    adam_eps: float = 1e-5
    """Adam epsilon (CleanRL uses 1e-5, not torch's 1e-8)."""
    num_envs: int = 4
    """Parallel envs; must equal the VecEnv's ``num_envs``."""
    num_steps: int = 128
    """Steps per env in each rollout; the batch is ``num_envs * num_steps`` transitions."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """Lambda of generalised advantage estimation."""
    num_minibatches: int = 4
    """Minibatches per epoch; must divide the batch size."""
    update_epochs: int = 4
    """Passes over the batch in each update."""
    norm_adv: bool = True
    """Normalise advantages to zero mean, unit std within each minibatch."""
    clip_coef: float = 0.2
    """Surrogate clipping range: the ratio is clipped to [1 - c, 1 + c]."""
    clip_vloss: bool = True
    """Clip the value update around the rollout's values by ``clip_coef`` (pessimistic max)."""
    ent_coef: float = 0.01
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip over all agent parameters."""
    target_kl: float | None = None
    """Stop an update's epochs early when approx_kl exceeds this (None: never)."""
    hidden_size: int = 64
    """Width of both hidden layers of the actor and of the critic."""
    norm_obs: bool = True
    """Update the running observation statistics (if False they stay at mean 0, var 1)."""
    clip_obs: float = 10.0
    """Normalised observations are clipped to [-clip_obs, clip_obs]."""
    return_window: int = 100
    """Finished episodes kept for ``UpdateStats.recent_return``."""

    @property
    def batch_size(self) -> int:
        """Transitions per update."""
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        """Transitions per gradient step."""
        return self.batch_size // self.num_minibatches

    @property
    def num_updates(self) -> int:
        """Updates that fit in ``total_timesteps``."""
        return self.total_timesteps // self.batch_size

    def validate(self) -> None:
        """Raise ValueError naming the first inconsistent field."""
        for name in ("torch_threads", "num_envs", "num_steps", "num_minibatches", "update_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"num_minibatches={self.num_minibatches} must divide the batch size "
                f"num_envs*num_steps={self.batch_size}"
            )
        if self.minibatch_size < 2:
            raise ValueError("minibatches need at least 2 transitions for advantage normalisation")
        if self.num_updates < 1:
            raise ValueError(
                f"total_timesteps={self.total_timesteps} is less than one batch ({self.batch_size})"
            )


# ---------------------------------------------------------------------------------------------
# The agent: what the trainer needs of one, and the default actor-critic
# ---------------------------------------------------------------------------------------------


class PPOAgent(Protocol):
    """What ``Trainer`` needs of an agent: an ``nn.Module`` over normalised observations.

    ``obs_norm`` maps raw observations to the normalised ones the rollout stores; the other
    methods take normalised observations. ``ActorCritic`` is the default implementation.
    """

    def obs_norm(self, obs_raw: torch.Tensor) -> torch.Tensor:
        """Normalised observations (B, D) of raw ones (B, D)."""
        ...

    def observe(self, obs_raw: torch.Tensor) -> None:
        """Merge raw observations into the running statistics."""
        ...

    def sample(
        self, obs_norm: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sampled actions (B,), their log-probs (B,) and the values (B,)."""
        ...

    def evaluate(
        self, obs_norm: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Log-probs of given actions, policy entropy and values, each (B,), for the loss."""
        ...

    def value(self, obs_norm: torch.Tensor) -> torch.Tensor:
        """Critic values (B,)."""
        ...

    def parameters(self) -> Iterator[nn.Parameter]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> Any: ...


AgentFactory = Callable[[int, int, PPOConfig, torch.Generator], PPOAgent]
"""Builds the trainer's agent: (obs_dim, num_actions, config, weight-init generator) -> agent."""


class RunningMeanStd(nn.Module):
    """Running per-feature mean and variance (parallel Welford update) with clipped normalisation.

    Statistics are float64 buffers (saved in ``state_dict``); ``forward`` normalises in the
    input's dtype. Starts at mean 0, var 1 with a tiny pseudo-count, like Gymnasium's version.
    Features listed in ``raw`` pass through unchanged (a feature an agent reads as it is, such
    as an episode's progress).
    """

    def __init__(
        self, dim: int, clip: float = 10.0, eps: float = 1e-8, raw: tuple[int, ...] = ()
    ) -> None:
        super().__init__()
        self.clip = clip
        self.eps = eps
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        keep = torch.zeros(dim, dtype=torch.bool)
        keep[list(raw)] = True
        self.register_buffer("keep", keep)  # features passed through as they are

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge a batch (B, dim) into the statistics (Chan et al. parallel algorithm)."""
        x = x.to(torch.float64).reshape(-1, self.mean.shape[0])
        batch_count = x.shape[0]
        batch_mean = x.mean(dim=0)
        batch_var = x.var(dim=0, unbiased=False)
        delta = batch_mean - self.mean
        total = self.count + batch_count
        m2 = (
            self.var * self.count
            + batch_var * batch_count
            + delta**2 * self.count * batch_count / total
        )
        self.mean += delta * batch_count / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalise raw observations and clip them."""
        mean = self.mean.to(x.dtype)
        std = torch.sqrt(self.var + self.eps).to(x.dtype)
        return torch.where(self.keep, x, torch.clamp((x - mean) / std, -self.clip, self.clip))


def layer_init(layer: nn.Linear, std: float, generator: torch.Generator | None) -> nn.Linear:
    """Orthogonal weights with gain ``std``, zero bias (CleanRL's init)."""
    nn.init.orthogonal_(layer.weight, std, generator=generator)
    nn.init.constant_(layer.bias, 0.0)
    return layer


def mlp(
    in_dim: int, hidden: int, out_dim: int, head_std: float, generator: torch.Generator | None
) -> nn.Sequential:
    """Two tanh hidden layers of width ``hidden`` and a linear head with gain ``head_std``."""
    return nn.Sequential(
        layer_init(nn.Linear(in_dim, hidden), math.sqrt(2), generator),
        nn.Tanh(),
        layer_init(nn.Linear(hidden, hidden), math.sqrt(2), generator),
        nn.Tanh(),
        layer_init(nn.Linear(hidden, out_dim), head_std, generator),
    )


class ActorCritic(nn.Module):
    """Separate actor and critic MLPs over normalised observations, Categorical actions.

    Methods taking ``obs_raw`` normalise inside; methods taking ``obs_norm`` expect observations
    already passed through ``obs_norm`` (what the rollout buffer stores). A subclass may widen
    the actor's input (``actor_inputs``, for features it computes itself), pass features
    through the normaliser unchanged (``raw``) and override ``policy_logits`` and ``observe``.
    """

    def __init__(
        self,
        obs_dim: int,
        num_actions: int,
        hidden_size: int = 64,
        clip_obs: float = 10.0,
        generator: torch.Generator | None = None,
        raw: tuple[int, ...] = (),
        actor_inputs: int | None = None,
    ) -> None:
        super().__init__()
        self.obs_norm = RunningMeanStd(obs_dim, clip=clip_obs, raw=raw)
        self.actor = mlp(actor_inputs or obs_dim, hidden_size, num_actions, 0.01, generator)
        self.critic = mlp(obs_dim, hidden_size, 1, 1.0, generator)

    @torch.no_grad()
    def observe(self, obs_raw: torch.Tensor) -> None:
        """Merge raw observations into the running statistics."""
        self.obs_norm.update(obs_raw)

    @property
    def actor_with_norm(self) -> nn.Module:
        """Raw observation -> logits, normalisation included (the module to export to ONNX)."""
        return NormalisedPolicy(self)

    def policy_logits(self, obs_norm: torch.Tensor) -> torch.Tensor:
        """Action logits (B, n) of normalised observations."""
        return self.actor(obs_norm)

    def logits(self, obs_raw: torch.Tensor) -> torch.Tensor:
        """Action logits for raw observations (B, D) -> (B, n)."""
        return self.policy_logits(self.obs_norm(obs_raw))

    @torch.no_grad()
    def act_deterministic(self, obs_raw: torch.Tensor) -> torch.Tensor:
        """Most probable action (argmax of the logits) for raw observations, int64 (B,)."""
        return torch.argmax(self.logits(obs_raw), dim=-1)

    def value(self, obs_norm: torch.Tensor) -> torch.Tensor:
        """Critic value (B,) of normalised observations."""
        return self.critic(obs_norm).squeeze(-1)

    def sample(
        self, obs_norm: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample actions from the policy; return (action, log-prob, value)."""
        dist = torch.distributions.Categorical(logits=self.policy_logits(obs_norm))
        action = torch.multinomial(dist.probs, 1, generator=generator).squeeze(-1)
        return action, dist.log_prob(action), self.value(obs_norm)

    def evaluate(
        self, obs_norm: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Log-prob of given actions, policy entropy and value, for the loss."""
        dist = torch.distributions.Categorical(logits=self.policy_logits(obs_norm))
        return dist.log_prob(action), dist.entropy(), self.value(obs_norm)


class NormalisedPolicy(nn.Module):
    """Raw observations -> action logits of an ``ActorCritic``, normalisation included (for
    ONNX)."""

    def __init__(self, agent: ActorCritic) -> None:
        super().__init__()
        self.agent = agent

    def forward(self, obs_raw: torch.Tensor) -> torch.Tensor:
        return self.agent.policy_logits(self.agent.obs_norm(obs_raw))


def default_agent(
    obs_dim: int, num_actions: int, config: PPOConfig, generator: torch.Generator
) -> ActorCritic:
    """The ``AgentFactory`` the trainer uses unless told otherwise: an ``ActorCritic`` of the
    config's width and observation clip."""
    return ActorCritic(obs_dim, num_actions, config.hidden_size, config.clip_obs, generator)


# ---------------------------------------------------------------------------------------------
# The algorithm: advantages, update statistics, the training loop
# ---------------------------------------------------------------------------------------------


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    final_values: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimates and value targets for a (T, N) rollout.

    Row t is the transition taken from ``values[t]``'s observation. Its successor value is
    ``values[t + 1]`` (``next_value`` after the last row) unless the step ended the episode: 0
    when terminated, ``final_values[t]`` (the value of ``info["final_obs"]``) when only truncated.
    The lambda-recursion stops at every episode end.
    """
    num_steps = rewards.shape[0]
    done = (terminated | truncated).to(rewards.dtype)
    bootstrap = torch.where(truncated & ~terminated, final_values, torch.zeros_like(final_values))
    advantages = torch.zeros_like(rewards)
    last_gae = torch.zeros_like(next_value)
    for t in reversed(range(num_steps)):
        successor = next_value if t == num_steps - 1 else values[t + 1]
        successor = successor * (1.0 - done[t]) + bootstrap[t]
        delta = rewards[t] + gamma * successor - values[t]
        last_gae = delta + gamma * gae_lambda * (1.0 - done[t]) * last_gae
        advantages[t] = last_gae
    return advantages, advantages + values


@dataclass
class UpdateStats:
    """What one PPO update measured; handed to the ``train`` callback."""

    update: int
    """1-based index of this update in the run."""
    global_step: int
    """Env steps taken so far (all envs)."""
    episode_returns: np.ndarray
    """Returns of the episodes that finished during this update's rollout."""
    episode_lengths: np.ndarray
    """Lengths of those episodes."""
    recent_return: float
    """Mean return of the last ``return_window`` finished episodes (nan before the first)."""
    learning_rate: float
    policy_loss: float
    value_loss: float
    entropy: float
    old_approx_kl: float
    approx_kl: float
    """k3 estimator of KL(old || new), last minibatch."""
    clipfrac: float
    """Fraction of transitions whose ratio was clipped, over the whole update."""
    explained_variance: float
    sps: float
    """Env steps per second of this update (rollout plus optimisation)."""

    @property
    def mean_return(self) -> float:
        """Mean return of the episodes finished in this update (nan if none)."""
        return float(self.episode_returns.mean()) if self.episode_returns.size else math.nan


class Trainer:
    """A PPO training run: agent, optimizer, RNGs, counters and the env's pending observation.

    ``make_agent`` builds the agent from the env's sizes, the config and the weight-init
    generator (default: ``default_agent``).
    """

    def __init__(
        self,
        env: VecEnv,
        config: PPOConfig | None = None,
        make_agent: AgentFactory | None = None,
    ) -> None:
        self.config = config = config or PPOConfig()
        config.validate()
        if env.num_envs != config.num_envs:
            raise ValueError(
                f"env has {env.num_envs} envs but PPOConfig.num_envs={config.num_envs}"
            )
        if not isinstance(env.single_action_space, gym.spaces.Discrete):
            raise ValueError(
                f"PPO here needs a Discrete action space, got {env.single_action_space}"
            )
        obs_space = env.single_observation_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"PPO here needs a 1-D Box observation space, got {obs_space}")
        torch.set_num_threads(config.torch_threads)
        self.env = env
        self.obs_dim = int(obs_space.shape[0])
        self.num_actions = int(env.single_action_space.n)
        root = np.random.SeedSequence(config.seed)
        init_seed, sample_seed, shuffle_seed, env_seed = root.spawn(4)
        init_gen = torch_generator(init_seed)
        make_agent = make_agent or default_agent
        self.agent = make_agent(self.obs_dim, self.num_actions, config, init_gen)
        self.optimizer = torch.optim.Adam(
            self.agent.parameters(), lr=config.learning_rate, eps=config.adam_eps
        )
        self.sample_gen = torch_generator(sample_seed)
        self.shuffle_rng = np.random.default_rng(shuffle_seed)
        self.env_seed = int(env_seed.generate_state(1, np.uint32)[0])
        self.global_step = 0
        self.update = 0
        self.recent_returns: list[float] = []
        obs, _ = env.reset(seed=self.env_seed)
        self.next_obs = self.observe(obs)

    def observe(self, obs: np.ndarray) -> torch.Tensor:
        """Take raw observations from the env into the running stats; return them as a tensor."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        if self.config.norm_obs:
            self.agent.observe(obs_t)
        return obs_t

    def learning_rate_at(self, update: int) -> float:
        """Learning rate of the 0-based ``update`` (linear decay to 0 at ``num_updates``)."""
        if not self.config.anneal_lr:
            return self.config.learning_rate
        return self.config.learning_rate * (1.0 - update / self.config.num_updates)

    def train(
        self,
        num_updates: int | None = None,
        callback: Callable[[UpdateStats], bool | None] | None = None,
    ) -> list[UpdateStats]:
        """Run ``num_updates`` updates (default: all that remain); a callback returning True stops.

        Returns the stats of every update run.
        """
        remaining = self.config.num_updates - self.update
        num_updates = remaining if num_updates is None else num_updates
        if num_updates > remaining:
            raise ValueError(
                f"{num_updates} updates asked, only {remaining} remain in total_timesteps="
                f"{self.config.total_timesteps}; raise total_timesteps for a longer run"
            )
        history = []
        for _ in range(num_updates):
            stats = self.train_one_update()
            history.append(stats)
            if callback is not None and callback(stats):
                break
        return history

    def train_one_update(self) -> UpdateStats:
        """Collect one rollout and optimise the agent on it."""
        cfg, agent, env = self.config, self.agent, self.env
        start = time.perf_counter()
        lr = self.learning_rate_at(self.update)
        for group in self.optimizer.param_groups:
            group["lr"] = lr

        shape = (cfg.num_steps, cfg.num_envs)
        obs_buf = torch.zeros(shape + (self.obs_dim,))
        actions = torch.zeros(shape, dtype=torch.int64)
        logprobs = torch.zeros(shape)
        rewards = torch.zeros(shape)
        values = torch.zeros(shape)
        terminated = torch.zeros(shape, dtype=torch.bool)
        truncated = torch.zeros(shape, dtype=torch.bool)
        final_values = torch.zeros(shape)
        ep_returns: list[float] = []
        ep_lengths: list[int] = []

        for step in range(cfg.num_steps):
            self.global_step += cfg.num_envs
            obs_norm = agent.obs_norm(self.next_obs)
            with torch.no_grad():
                action, logprob, value = agent.sample(obs_norm, self.sample_gen)
            obs_buf[step] = obs_norm
            actions[step] = action
            logprobs[step] = logprob
            values[step] = value
            obs, reward, term, trunc, info = env.step(action.numpy())
            rewards[step] = torch.as_tensor(np.asarray(reward, dtype=np.float32))
            terminated[step] = torch.as_tensor(np.asarray(term, dtype=bool))
            truncated[step] = torch.as_tensor(np.asarray(trunc, dtype=bool))
            cut = truncated[step] & ~terminated[step]
            if cut.any():
                final = torch.as_tensor(np.asarray(info["final_obs"], dtype=np.float32))[cut]
                with torch.no_grad():
                    final_values[step, cut] = agent.value(agent.obs_norm(final))
            done = np.asarray(term) | np.asarray(trunc)
            ep_returns.extend(np.asarray(info["episode_return"])[done].tolist())
            ep_lengths.extend(np.asarray(info["episode_length"])[done].tolist())
            self.next_obs = self.observe(obs)

        with torch.no_grad():
            next_value = agent.value(agent.obs_norm(self.next_obs))
        advantages, returns = compute_gae(
            rewards,
            values,
            terminated,
            truncated,
            final_values,
            next_value,
            cfg.gamma,
            cfg.gae_lambda,
        )

        b_obs = obs_buf.reshape(-1, self.obs_dim)
        b_actions = actions.reshape(-1)
        b_logprobs = logprobs.reshape(-1)
        b_advantages = advantages.reshape(-1)
        b_returns = returns.reshape(-1)
        b_values = values.reshape(-1)

        b_inds = np.arange(cfg.batch_size)
        clipfracs = []
        for _epoch in range(cfg.update_epochs):
            self.shuffle_rng.shuffle(b_inds)
            for begin in range(0, cfg.batch_size, cfg.minibatch_size):
                mb = torch.as_tensor(b_inds[begin : begin + cfg.minibatch_size])
                new_logprob, entropy, new_value = agent.evaluate(b_obs[mb], b_actions[mb])
                logratio = new_logprob - b_logprobs[mb]
                ratio = logratio.exp()
                with torch.no_grad():
                    old_approx_kl = (-logratio).mean()
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs.append(((ratio - 1.0).abs() > cfg.clip_coef).float().mean().item())

                mb_adv = b_advantages[mb]
                if cfg.norm_adv:
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)

                pg_loss1 = -mb_adv * ratio
                pg_loss2 = -mb_adv * torch.clamp(ratio, 1 - cfg.clip_coef, 1 + cfg.clip_coef)
                pg_loss = torch.max(pg_loss1, pg_loss2).mean()

                if cfg.clip_vloss:
                    v_loss_unclipped = (new_value - b_returns[mb]) ** 2
                    v_clipped = b_values[mb] + torch.clamp(
                        new_value - b_values[mb], -cfg.clip_coef, cfg.clip_coef
                    )
                    v_loss_clipped = (v_clipped - b_returns[mb]) ** 2
                    v_loss = 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean()
                else:
                    v_loss = 0.5 * ((new_value - b_returns[mb]) ** 2).mean()

                entropy_loss = entropy.mean()
                loss = pg_loss - cfg.ent_coef * entropy_loss + cfg.vf_coef * v_loss

                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
                self.optimizer.step()

            if cfg.target_kl is not None and approx_kl.item() > cfg.target_kl:
                break

        var_y = b_returns.var().item()
        explained_var = math.nan if var_y == 0 else 1 - (b_returns - b_values).var().item() / var_y
        self.update += 1
        self.recent_returns = (self.recent_returns + ep_returns)[-cfg.return_window :]
        elapsed = time.perf_counter() - start
        return UpdateStats(
            update=self.update,
            global_step=self.global_step,
            episode_returns=np.asarray(ep_returns, dtype=np.float64),
            episode_lengths=np.asarray(ep_lengths, dtype=np.int64),
            recent_return=float(np.mean(self.recent_returns)) if self.recent_returns else math.nan,
            learning_rate=lr,
            policy_loss=pg_loss.item(),
            value_loss=v_loss.item(),
            entropy=entropy_loss.item(),
            old_approx_kl=old_approx_kl.item(),
            approx_kl=approx_kl.item(),
            clipfrac=float(np.mean(clipfracs)),
            explained_variance=explained_var,
            sps=cfg.batch_size / elapsed if elapsed > 0 else math.inf,
        )

    # -- checkpoints --------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue this run exactly (see ``save``)."""
        env_state = self.env.get_state() if isinstance(self.env, StatefulVecEnv) else None
        return {
            "format": CHECKPOINT_FORMAT,
            "config": dataclasses.asdict(self.config),
            "agent": self.agent.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "sample_gen": self.sample_gen.get_state(),
            "shuffle_rng": self.shuffle_rng.bit_generator.state,
            "global_step": self.global_step,
            "update": self.update,
            "recent_returns": list(self.recent_returns),
            "next_obs": self.next_obs.clone(),
            "env_state": env_state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict``; the config must match this trainer's (threads may differ).

        Without an env state (env not a ``StatefulVecEnv``) the env is reset with a seed derived
        from the run's seed and update count, and the continuation is no longer exact.
        """
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"not a {CHECKPOINT_FORMAT} checkpoint (format={state.get('format')})")
        saved = {k: v for k, v in state["config"].items() if k != "torch_threads"}
        ours = {k: v for k, v in dataclasses.asdict(self.config).items() if k != "torch_threads"}
        diff = sorted(k for k in ours if saved.get(k) != ours[k])
        if diff:
            detail = ", ".join(f"{k}: checkpoint {saved.get(k)!r} vs {ours[k]!r}" for k in diff)
            raise ValueError(f"checkpoint was made with a different PPOConfig ({detail})")
        try:
            self.agent.load_state_dict(state["agent"])
        except RuntimeError as e:  # another agent shape (hidden size, extra modules)
            raise ValueError(f"checkpoint holds an agent of another shape ({e})") from None
        self.optimizer.load_state_dict(state["optimizer"])
        self.sample_gen.set_state(state["sample_gen"])
        self.shuffle_rng.bit_generator.state = state["shuffle_rng"]
        self.global_step = int(state["global_step"])
        self.update = int(state["update"])
        self.recent_returns = list(state["recent_returns"])
        if state["env_state"] is not None and isinstance(self.env, StatefulVecEnv):
            self.env.set_state(state["env_state"])
            self.next_obs = state["next_obs"].clone()
        else:
            seed = int(np.random.SeedSequence([self.config.seed, self.update]).generate_state(1)[0])
            obs, _ = self.env.reset(seed=seed)
            self.next_obs = self.observe(obs)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write a checkpoint atomically (``sim.jsonio.atomic_write_bytes``: a temp file in the
        same directory, then a rename)."""
        save_torch(self.state_dict(), path)

    def load(self, path: str | os.PathLike[str]) -> None:
        """Restore a checkpoint written by ``save``; it is unpickled, so load only trusted files."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no checkpoint at {path}")
        self.load_state_dict(torch.load(path, map_location="cpu", weights_only=False))


# ---------------------------------------------------------------------------------------------
# Plumbing: generators and atomic saves
# ---------------------------------------------------------------------------------------------


def torch_generator(seed: np.random.SeedSequence) -> torch.Generator:
    """A CPU torch generator seeded from a SeedSequence (no global RNG touched)."""
    return torch.Generator().manual_seed(int(seed.generate_state(1, np.uint64)[0] >> 1))


def save_torch(obj: Any, path: str | os.PathLike[str]) -> None:
    """``torch.save`` to `path` atomically (a temp file in the same folder, then a rename)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())
