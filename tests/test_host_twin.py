"""The digital twin builds, step for step, the observations the policy was trained on, and the
SIL plant with nominal physics is the twin's model exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from host.plant import Plant, mask_to_valves, valves_to_mask
from host.twin import Twin

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "tests" / "data" / "small_policy.onnx"


@pytest.fixture(scope="module")
def policy():
    from export.policy import load_policy

    return load_policy(POLICY)


def test_twin_observations_match_the_training_env(policy):
    env_mod = pytest.importorskip("codesign.env", reason="needs the training extras")
    from codesign.tasks import get_task

    EnvConfig, TrussEnv = env_mod.EnvConfig, env_mod.TrussEnv

    cfg = EnvConfig(control_period_s=policy.control_period, episode_seconds=policy.episode_seconds)
    env = TrussEnv(
        policy.truss, policy.channels, get_task(policy.task), cfg, policy.channel_map.contraction
    )
    obs, _ = env.reset(seed=0)
    twin = Twin(policy.truss, policy.channels, policy.channel_map.contraction)
    n = round(policy.episode_seconds / policy.control_period)
    np.testing.assert_allclose(twin.observation(0.0), obs, atol=1e-6)
    for k in range(n):
        mask = valves_to_mask(policy(twin.observation(k / n)))
        obs, _, done, _, _ = env.step(mask)
        twin.step(mask, policy.control_period)
        np.testing.assert_allclose(twin.observation((k + 1) / n), obs, atol=1e-6)
        if done:
            break


def test_nominal_plant_is_the_twin(policy):
    twin = Twin(policy.truss, policy.channels)
    plant = Plant(policy.truss, policy.channels)
    for mask in (0b001, 0b011, 0b110, 0b000):
        twin.step(mask, 0.5)
        plant.set_mask(mask)
        plant.advance_to(plant.sim.time + 0.5)
        np.testing.assert_array_equal(plant.sim.positions[0], twin.state()[0])


def test_mask_bits_are_channels():
    assert mask_to_valves(0b101, 3).tolist() == [True, False, True]
    assert valves_to_mask(np.array([True, False, True])) == 0b101
    assert mask_to_valves(0xFF, 3).tolist() == [True, True, True]  # outputs beyond the truss
