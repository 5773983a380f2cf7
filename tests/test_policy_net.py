"""The truss policy network: the sequence prior, the nominal anchor, the plan agent, specs."""

from __future__ import annotations

import functools
import io
import math
import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")
gym = pytest.importorskip("gymnasium")

from codesign.policy_net import (  # noqa: E402
    Agent,
    NominalAnchor,
    SequencePrior,
    agent_factory,
    agent_from_specs,
    agent_specs,
    plan_agent,
)
from codesign.ppo import PPOConfig, Trainer, layer_init  # noqa: E402
from codesign.vecenv import GymVecEnv  # noqa: E402


def _assert_onnx_matches(agent: Agent, obs: torch.Tensor, ort) -> None:
    """The agent's `actor_with_norm`, exported to ONNX, gives its logits on `obs`."""
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            agent.actor_with_norm,
            (torch.zeros(2, obs.shape[1]),),
            buffer,
            dynamo=False,
            input_names=["obs"],
            output_names=["logits"],
            opset_version=17,
            dynamic_axes={"obs": {0: "batch"}, "logits": {0: "batch"}},
        )
    (logits,) = ort.InferenceSession(buffer.getvalue()).run(None, {"obs": obs.numpy()})
    np.testing.assert_allclose(logits, agent.logits(obs).detach().numpy(), rtol=1e-5, atol=1e-5)


def _prior_agent(plan: list[int], dim: int = 6, actions: int = 8) -> Agent:
    prior = SequencePrior(plan, actions, index=dim - 1, weight=math.log(9.0))
    agent = Agent(
        dim, actions, hidden_size=16, generator=torch.Generator().manual_seed(0), prior=prior
    )
    gen = torch.Generator().manual_seed(4)
    agent.obs_norm.update(torch.randn(300, dim, generator=gen) * 5 + 3)
    return agent


def test_sequence_prior_makes_the_initial_argmax_the_plan_from_any_state() -> None:
    """Whatever the other features, at progress t/n the argmax is the plan's action t, the
    progress feature is not normalised, and each valve initially follows the plan with
    probability 0.9 (sigmoid of the weight), independently of the others."""
    plan = [3, 3, 5, 0, 7, 1]
    agent = _prior_agent(plan)
    n = len(plan)
    gen = torch.Generator().manual_seed(5)
    for t in range(n + 1):
        obs = torch.randn(64, 6, generator=gen) * 50
        obs[:, -1] = t / n
        assert agent.obs_norm(obs)[:, -1].tolist() == pytest.approx(obs[:, -1].tolist())
        want = plan[min(t, n - 1)]
        assert agent.act_deterministic(obs).tolist() == [want] * 64
        probs = torch.softmax(agent.logits(obs).detach(), -1).mean(0)
        for a in range(8):
            differ = bin(a ^ want).count("1")
            assert float(probs[a]) == pytest.approx(0.9 ** (3 - differ) * 0.1**differ, abs=0.01)


def test_sequence_prior_round_trips_and_exports_to_onnx() -> None:
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    agent = _prior_agent([1, 2, 3, 4])
    torch.nn.init.normal_(
        agent.actor[4].weight, std=2.0, generator=torch.Generator().manual_seed(6)
    )
    twin = Agent(6, 8, hidden_size=16, prior=SequencePrior.from_spec(agent.prior.spec(), 8))
    twin.load_state_dict(agent.state_dict())
    obs = torch.randn(40, 6, generator=torch.Generator().manual_seed(7)) * 4
    obs[:, -1] = torch.arange(40) % 5 / 4
    torch.testing.assert_close(twin.logits(obs), agent.logits(obs))
    _assert_onnx_matches(agent, obs, ort)
    with pytest.raises(ValueError, match="actions must be in"):
        SequencePrior([0, 9], 8, index=5, weight=1.0)
    with pytest.raises(ValueError, match="power of 2"):
        SequencePrior([0, 1], 6, index=5, weight=1.0)


def _anchored_agent(n: int = 5, dim: int = 6, actions: int = 8) -> tuple[Agent, torch.Tensor]:
    gen = torch.Generator().manual_seed(11)
    reference = torch.randn(n, dim, generator=gen) * 3
    reference[:, -1] = torch.arange(n) / n
    agent = Agent(
        dim,
        actions,
        hidden_size=16,
        generator=torch.Generator().manual_seed(0),
        anchor=NominalAnchor(reference, actions, index=dim - 1),
    )
    layer_init(agent.actor[4], 2.0, gen)
    agent.obs_norm.update(torch.randn(300, dim, generator=gen) * 5 + 3)
    return agent, reference


def _off_reference(n: int, dim: int = 6, batch: int = 60) -> torch.Tensor:
    obs = torch.randn(batch, dim, generator=torch.Generator().manual_seed(12)) * 4
    obs[:, -1] = torch.arange(batch) % n / n
    return obs


def test_nominal_anchor_pins_the_reference_path_and_leaves_the_rest_to_the_actor() -> None:
    """Pinning changes no logit anywhere; afterwards, however the actor and the normaliser
    change, the logits on the reference stay the pinned ones, and off it they move."""
    agent, reference = _anchored_agent()
    obs = _off_reference(5)
    before_ref, before_off = agent.logits(reference).detach(), agent.logits(obs).detach()
    assert agent.anchor.pin(agent) == 0
    torch.testing.assert_close(agent.logits(reference), before_ref)
    torch.testing.assert_close(agent.logits(obs), before_off)
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(13)))
    agent.obs_norm.update(torch.randn(50, 6, generator=torch.Generator().manual_seed(14)))
    torch.testing.assert_close(agent.logits(reference), before_ref, rtol=0, atol=1e-5)
    assert float((agent.logits(obs).detach() - before_off).abs().max()) > 0.1
    # the one thing training may change on the path: each step's positive temperature
    with torch.no_grad():
        agent.anchor.log_scale.copy_(torch.tensor([-2.0, -0.5, 0.0, 1.0, 3.0]))
    scaled = agent.logits(reference).detach()
    torch.testing.assert_close(
        scaled, before_ref * agent.anchor.log_scale.exp()[:, None], rtol=1e-5, atol=1e-5
    )
    assert torch.equal(scaled.argmax(-1), before_ref.argmax(-1))


def test_a_fading_anchor_pins_the_path_and_lets_go_far_from_it() -> None:
    agent, reference = _anchored_agent()
    agent.anchor.fade = 0.5
    obs = reference + 30.0 * torch.randn(5, 6, generator=torch.Generator().manual_seed(16))
    obs[:, -1] = reference[:, -1]
    free = agent.logits(obs).detach()
    agent.anchor.pin(agent, [3, 3, 5, 0, 7])
    assert agent.act_deterministic(reference).tolist() == [3, 3, 5, 0, 7]
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(17)))
    assert agent.act_deterministic(reference).tolist() == [3, 3, 5, 0, 7]
    norm = agent.obs_norm
    dev = agent.anchor.deviation(norm(obs), norm(reference), norm)
    assert float(agent.anchor.pull(dev).max()) < 1e-6  # far away: the actor alone
    ours = agent.actor(torch.cat([norm(obs), dev], -1)).detach()
    torch.testing.assert_close(agent.logits(obs).detach(), ours, rtol=0, atol=1e-4)
    assert not torch.allclose(ours, free)
    with pytest.raises(ValueError, match="fade must be > 0"):
        NominalAnchor(reference, 8, index=5, fade=0.0)


def test_nominal_anchor_scales_deviations_to_their_running_spread() -> None:
    """The actor's deviation input is exactly 0 on the path and, for deviations 1/1000 of
    the observations' spread, of order 1 once the anchor has observed such deviations."""
    agent, reference = _anchored_agent()
    gen = torch.Generator().manual_seed(15)
    steps = torch.arange(400) % 5
    near = reference[steps] + 0.005 * torch.randn(400, 6, generator=gen)
    near[:, -1] = reference[steps, -1]
    agent.observe(near)
    anchor, norm = agent.anchor, agent.obs_norm
    on_path = anchor.deviation(norm(reference), norm(reference), norm)
    assert torch.equal(on_path, torch.zeros_like(on_path))
    dev = anchor.deviation(norm(near), norm(reference[steps]), norm)
    rms = dev[:, :-1].pow(2).mean(0).sqrt()
    assert torch.all((rms > 0.8) & (rms < 1.2)), rms
    assert float((norm(near) - norm(reference[steps])).abs().max()) < 0.01


def test_nominal_anchor_pinned_to_a_plan_follows_it_and_round_trips_to_onnx() -> None:
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    agent, reference = _anchored_agent()
    agent.anchor.fade = 3.0  # the default width's pull, fading, must export too
    plan = [3, 3, 5, 0, 7]
    unpinned = agent.act_deterministic(reference).tolist()
    fixed = agent.anchor.pin(agent, plan)
    assert fixed == sum(a != b for a, b in zip(unpinned, plan, strict=True))
    assert fixed > 0
    assert agent.act_deterministic(reference).tolist() == plan
    with pytest.raises(ValueError, match="plan has 2 steps, the reference 5"):
        agent.anchor.pin(agent, [0, 1])
    twin = agent_from_specs(6, 8, 16, 10.0, agent_specs(agent))
    twin.load_state_dict(agent.state_dict())
    obs = torch.cat([reference, _off_reference(5)])
    torch.testing.assert_close(twin.logits(obs), agent.logits(obs))
    _assert_onnx_matches(agent, obs, ort)
    with pytest.raises(ValueError, match=r"reference must be \(n, D\)"):
        NominalAnchor(torch.zeros(0, 6), 8, index=5)


def test_plan_agent_replays_the_plan_whatever_its_observation() -> None:
    plan = [6, 1, 1, 4]
    agent = plan_agent(6, SequencePrior(plan, 8, index=5, weight=1.0), hidden_size=16)
    obs = torch.randn(80, 6, generator=torch.Generator().manual_seed(8)) * 30
    obs[:, -1] = torch.arange(80) % 4 / 4
    want = torch.as_tensor(plan)[torch.arange(80) % 4]
    assert torch.equal(agent.act_deterministic(obs), want)


def test_agent_factory_gives_the_trainer_an_anchored_agent() -> None:
    """Without an anchor the trainer's agent is exactly PPO's default one (same weights for
    the same seed); with one, the actor also reads the deviation and training runs."""
    config = PPOConfig(seed=7, total_timesteps=2 * 32, num_envs=2, num_steps=32, num_minibatches=2)
    env = functools.partial(GymVecEnv, [functools.partial(gym.make, "CartPole-v1")] * 2)
    plain, ours = Trainer(env(), config), Trainer(env(), config, agent_factory())
    assert isinstance(ours.agent, Agent) and ours.agent.anchor is None
    assert plain.agent.state_dict().keys() == ours.agent.state_dict().keys()
    for key, value in plain.agent.state_dict().items():
        assert torch.equal(value, ours.agent.state_dict()[key]), key
    reference = torch.zeros(4, 4)
    reference[:, 0] = torch.arange(4) / 4
    anchored = Trainer(env(), config, agent_factory(NominalAnchor(reference, 2, index=0)))
    assert anchored.agent.anchor is not None and anchored.agent.actor[0].in_features == 8
    assert len(anchored.train(1)) == 1
