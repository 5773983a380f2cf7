"""PPO trainer and VecEnv adapter: learning CartPole, exact resume, autoreset, normalisation."""

from __future__ import annotations

import functools
import io
import math
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
gym = pytest.importorskip("gymnasium")

from codesign.ppo import (  # noqa: E402
    ActorCritic,
    PPOConfig,
    RunningMeanStd,
    Trainer,
    UpdateStats,
    compute_gae,
)
from codesign.vecenv import GymVecEnv, StatefulVecEnv, VecEnv, derive_env_seeds  # noqa: E402


def cartpole_vec(num_envs: int, **kwargs: object) -> GymVecEnv:
    """``num_envs`` CartPole-v1 envs behind the VecEnv adapter."""
    return GymVecEnv([functools.partial(gym.make, "CartPole-v1", **kwargs)] * num_envs)


def deterministic_return(agent: ActorCritic, seed: int) -> float:
    """Return of one greedy CartPole-v1 episode."""
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        action = int(agent.act_deterministic(torch.as_tensor(obs[None]))[0])
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        done = terminated or truncated
    return total


# Settings under which PPO reaches a mean return of 400 well inside the 500k-step budget
# (measured steps and times: docs/experiments.md).
CARTPOLE_CONFIG = PPOConfig(
    seed=1,
    total_timesteps=500_000,
    learning_rate=1e-3,
    num_envs=8,
    num_steps=256,
    num_minibatches=8,
    return_window=50,
)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_ppo_learns_cartpole_within_500k_steps() -> None:
    cfg = CARTPOLE_CONFIG
    trainer = Trainer(cartpole_vec(cfg.num_envs), cfg)
    finished = 0

    def reached(stats: UpdateStats) -> bool:
        nonlocal finished
        finished += stats.episode_returns.size
        return finished >= cfg.return_window and stats.recent_return >= 400.0

    start = time.perf_counter()
    history = trainer.train(callback=reached)
    elapsed = time.perf_counter() - start
    last = history[-1]
    print(f"CartPole: {last.global_step} env steps, {elapsed:.1f} s, {last.sps:.0f} SPS")
    assert last.recent_return >= 400.0, f"mean of last 50 returns {last.recent_return:.1f}"
    assert last.global_step <= 500_000
    greedy = [deterministic_return(trainer.agent, seed) for seed in range(100, 105)]
    assert np.mean(greedy) >= 400.0, greedy


TINY_CONFIG = PPOConfig(
    seed=7,
    total_timesteps=6 * 2 * 32,
    num_envs=2,
    num_steps=32,
    num_minibatches=2,
    update_epochs=2,
)


def comparable(stats: UpdateStats) -> tuple:
    """The deterministic fields of an UpdateStats (everything but timing)."""
    return (
        stats.update,
        stats.global_step,
        stats.episode_returns.tolist(),
        stats.learning_rate,
        stats.policy_loss,
        stats.value_loss,
        stats.entropy,
        stats.approx_kl,
        stats.clipfrac,
    )


def test_checkpoint_resume_is_exact(tmp_path: Path) -> None:
    # CartPole truncated at 20 steps so that the tiny run crosses truncations and terminations.
    straight = Trainer(cartpole_vec(2, max_episode_steps=20), TINY_CONFIG)
    full = straight.train(6)

    first = Trainer(cartpole_vec(2, max_episode_steps=20), TINY_CONFIG)
    head = first.train(3)
    path = tmp_path / "run.pt"
    first.save(path)
    first.train(1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.pt"], "temp file left behind"

    resumed = Trainer(cartpole_vec(2, max_episode_steps=20), TINY_CONFIG)
    resumed.load(path)
    assert resumed.update == 3 and resumed.global_step == 3 * 64
    tail = resumed.train(3)

    assert [comparable(s) for s in head + tail] == [comparable(s) for s in full]
    for key, value in straight.agent.state_dict().items():
        assert torch.equal(value, resumed.agent.state_dict()[key]), key
    assert torch.equal(straight.next_obs, resumed.next_obs)
    with pytest.raises(ValueError, match="updates asked"):
        resumed.train(1)


class StatelessVecEnv:
    """A VecEnv without get_state/set_state (forwards to a GymVecEnv)."""

    def __init__(self, inner: GymVecEnv) -> None:
        self.inner = inner
        self.num_envs = inner.num_envs
        self.single_observation_space = inner.single_observation_space
        self.single_action_space = inner.single_action_space

    def reset(self, seed: int | None = None) -> tuple:
        return self.inner.reset(seed)

    def step(self, actions: np.ndarray) -> tuple:
        return self.inner.step(actions)


def test_resume_without_env_state_resets_env(tmp_path: Path) -> None:
    env = StatelessVecEnv(cartpole_vec(2))
    assert isinstance(env, VecEnv) and not isinstance(env, StatefulVecEnv)
    first = Trainer(env, TINY_CONFIG)
    first.train(2)
    first.save(tmp_path / "run.pt")
    resumed = Trainer(StatelessVecEnv(cartpole_vec(2)), TINY_CONFIG)
    resumed.load(tmp_path / "run.pt")
    assert resumed.update == 2
    for key, value in first.agent.state_dict().items():
        if not key.startswith("obs_norm"):
            assert torch.equal(value, resumed.agent.state_dict()[key]), key
    assert resumed.agent.obs_norm.count.item() == pytest.approx(
        first.agent.obs_norm.count.item() + 2, abs=1e-3
    )
    assert len(resumed.train(1)) == 1


def test_load_refuses_other_config(tmp_path: Path) -> None:
    trainer = Trainer(cartpole_vec(2), TINY_CONFIG)
    trainer.save(tmp_path / "a.pt")
    other = Trainer(cartpole_vec(2), PPOConfig(**{**TINY_CONFIG.__dict__, "gamma": 0.9}))
    with pytest.raises(ValueError, match="gamma"):
        other.load(tmp_path / "a.pt")


def test_same_seed_same_run_different_seed_different_run() -> None:
    a = Trainer(cartpole_vec(2), TINY_CONFIG).train(2)
    b = Trainer(cartpole_vec(2), TINY_CONFIG).train(2)
    c = Trainer(cartpole_vec(2), PPOConfig(**{**TINY_CONFIG.__dict__, "seed": 8})).train(2)
    assert [comparable(s) for s in a] == [comparable(s) for s in b]
    assert [comparable(s) for s in a] != [comparable(s) for s in c]


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="num_minibatches"):
        PPOConfig(num_envs=3, num_steps=5, num_minibatches=4).validate()
    with pytest.raises(ValueError, match="num_envs"):
        Trainer(cartpole_vec(3), TINY_CONFIG)


def test_gymvecenv_same_step_autoreset_matches_single_envs() -> None:
    """Each sub-env behaves exactly like a lone env seeded with its derived seed."""
    num_envs, seed, limit = 3, 123, 15
    vec = cartpole_vec(num_envs, max_episode_steps=limit)
    assert isinstance(vec, VecEnv) and isinstance(vec, StatefulVecEnv)
    singles = [gym.make("CartPole-v1", max_episode_steps=limit) for _ in range(num_envs)]
    seeds = derive_env_seeds(seed, num_envs)
    assert len(set(seeds)) == num_envs

    obs, _ = vec.reset(seed=seed)
    assert obs.shape == (num_envs, 4) and obs.dtype == np.float32
    expected = np.stack([env.reset(seed=s)[0] for env, s in zip(singles, seeds, strict=True)])
    np.testing.assert_array_equal(obs, expected)

    rng = np.random.default_rng(0)
    returns = np.zeros(num_envs)
    lengths = np.zeros(num_envs, dtype=int)
    seen_terminated = seen_truncated = False
    for _ in range(200):
        actions = rng.integers(0, 2, size=num_envs).astype(np.int64)
        obs, reward, terminated, truncated, info = vec.step(actions)
        assert reward.shape == terminated.shape == truncated.shape == (num_envs,)
        assert terminated.dtype == truncated.dtype == np.bool_
        done = terminated | truncated
        np.testing.assert_array_equal(info["_final_obs"], done)
        for i, env in enumerate(singles):
            o, r, term, trunc, _ = env.step(int(actions[i]))
            assert (term, trunc, r) == (terminated[i], truncated[i], reward[i])
            returns[i] += r
            lengths[i] += 1
            if term or trunc:
                np.testing.assert_array_equal(info["final_obs"][i], o)
                assert info["episode_return"][i] == returns[i]
                assert info["episode_length"][i] == lengths[i]
                returns[i], lengths[i] = 0.0, 0
                o, _ = env.reset()
                assert not np.array_equal(info["final_obs"][i], obs[i])
            np.testing.assert_array_equal(obs[i], o)
        seen_terminated |= bool(terminated.any())
        seen_truncated |= bool((truncated & ~terminated).any())
    assert seen_terminated and seen_truncated


def test_gymvecenv_state_round_trip() -> None:
    vec = cartpole_vec(2)
    vec.reset(seed=5)
    vec.step(np.array([0, 1]))
    state = vec.get_state()
    after = [vec.step(np.array([1, 1]))[0] for _ in range(30)]
    vec.set_state(state)
    again = [vec.step(np.array([1, 1]))[0] for _ in range(30)]
    np.testing.assert_array_equal(np.stack(after), np.stack(again))
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.array([0, 1, 0]))


def test_gae_bootstraps_truncation_with_final_value() -> None:
    gamma, lam = 0.9, 0.8
    rewards = torch.tensor([[1.0, 1.0], [2.0, 2.0]])
    values = torch.tensor([[0.5, 0.5], [0.3, 0.3]])
    # Env 0 is truncated at step 0, env 1 terminated at step 0; both continue in a new episode.
    terminated = torch.tensor([[False, True], [False, False]])
    truncated = torch.tensor([[True, False], [False, False]])
    final_values = torch.tensor([[4.0, 4.0], [0.0, 0.0]])
    next_value = torch.tensor([0.7, 0.7])
    adv, ret = compute_gae(
        rewards, values, terminated, truncated, final_values, next_value, gamma, lam
    )
    last = 2.0 + gamma * 0.7 - 0.3
    assert adv[1].tolist() == pytest.approx([last, last])
    assert adv[0, 0].item() == pytest.approx(1.0 + gamma * 4.0 - 0.5)
    assert adv[0, 1].item() == pytest.approx(1.0 - 0.5)
    torch.testing.assert_close(ret, adv + values)


def test_running_mean_std_matches_numpy() -> None:
    rms = RunningMeanStd(3)
    data = np.random.default_rng(1).normal([5.0, -2.0, 0.0], [2.0, 0.5, 10.0], size=(1000, 3))
    for chunk in np.array_split(data, 7):
        rms.update(torch.as_tensor(chunk))
    np.testing.assert_allclose(rms.mean.numpy(), data.mean(0), rtol=1e-6)
    np.testing.assert_allclose(rms.var.numpy(), data.var(0), rtol=1e-5)
    assert rms.count.item() == pytest.approx(1000, abs=1e-3)


def test_normalisation_is_used_by_act_deterministic() -> None:
    agent = ActorCritic(3, 4, hidden_size=16, generator=torch.Generator().manual_seed(0))
    for layer in (agent.actor[0], agent.actor[2], agent.actor[4]):
        torch.nn.init.normal_(layer.weight, generator=torch.Generator().manual_seed(1))
    obs = torch.as_tensor(
        np.random.default_rng(2).normal([100.0, -50.0, 3.0], [10.0, 5.0, 1.0], size=(256, 3)),
        dtype=torch.float32,
    )
    before = agent.act_deterministic(obs)
    agent.obs_norm.update(obs)
    assert {"obs_norm.mean", "obs_norm.var", "obs_norm.count"} <= set(agent.state_dict())
    after = agent.act_deterministic(obs)
    mean = agent.obs_norm.mean.float()
    std = torch.sqrt(agent.obs_norm.var + agent.obs_norm.eps).float()
    manual = agent.actor(torch.clamp((obs - mean) / std, -10.0, 10.0))
    torch.testing.assert_close(agent.logits(obs), manual)
    torch.testing.assert_close(after, manual.argmax(-1))
    assert not torch.equal(before, after)
    huge = torch.full((1, 3), 1e9)
    torch.testing.assert_close(agent.logits(huge), agent.actor(torch.full((1, 3), 10.0)))


def test_trainer_updates_obs_stats() -> None:
    trainer = Trainer(cartpole_vec(2), TINY_CONFIG)
    trainer.train(1)
    count = trainer.agent.obs_norm.count.item()
    assert count == pytest.approx(2 * (32 + 1), abs=1e-3)
    assert not torch.equal(trainer.agent.obs_norm.var, torch.ones(4, dtype=torch.float64))
    frozen = Trainer(cartpole_vec(2), PPOConfig(**{**TINY_CONFIG.__dict__, "norm_obs": False}))
    frozen.train(1)
    assert torch.equal(frozen.agent.obs_norm.mean, torch.zeros(4, dtype=torch.float64))


def test_trainer_builds_its_agent_with_the_given_factory() -> None:
    calls = []

    def make(obs_dim: int, num_actions: int, config: PPOConfig, generator) -> ActorCritic:
        calls.append((obs_dim, num_actions, config.seed))
        return ActorCritic(obs_dim, num_actions, 8, config.clip_obs, generator)

    trainer = Trainer(cartpole_vec(2), TINY_CONFIG, make)
    assert calls == [(4, 2, TINY_CONFIG.seed)]
    assert trainer.agent.actor[0].out_features == 8
    assert len(trainer.train(1)) == 1


def test_onnx_export_contains_normalisation() -> None:
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    agent = ActorCritic(4, 2)
    agent.obs_norm.update(torch.randn(500, 4, generator=torch.Generator().manual_seed(0)) * 3 + 2)
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            agent.actor_with_norm,
            (torch.zeros(1, 4),),
            buffer,
            dynamo=False,
            input_names=["obs"],
            output_names=["logits"],
            dynamic_axes={"obs": {0: "batch"}, "logits": {0: "batch"}},
        )
    session = ort.InferenceSession(buffer.getvalue())
    obs = np.random.default_rng(3).normal(2.0, 5.0, size=(8, 4)).astype(np.float32)
    (logits,) = session.run(None, {"obs": obs})
    expected = agent.logits(torch.as_tensor(obs)).detach().numpy()
    np.testing.assert_allclose(logits, expected, rtol=1e-5, atol=1e-6)
    assert not math.isclose(float(np.abs(logits).sum()), 0.0)
