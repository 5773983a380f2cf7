"""Regenerate `small_policy.onnx` and `small_policy_golden.json`: a small truss-policy/1 model
for `examples/small.json` with golden (observation, logits, action, valves) rows, so host tests
can check a policy without torch.

The agent is `codesign.policy_net.Agent` with seeded weights (its head at gain 1 so the
logits are well apart) and observation statistics from random rollouts; the golden
observations come from other random rollouts of the same env. Run from the repository root:

    .venv/bin/python tests/data/make_small_policy.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from codesign.env import EnvConfig, TrussVecEnv  # noqa: E402
from codesign.policy_net import Agent  # noqa: E402
from codesign.ppo import layer_init, torch_generator  # noqa: E402
from codesign.tasks import get_task  # noqa: E402
from export.design_files import _channels_doc, channel_map  # noqa: E402
from export.onnx_export import export_policy  # noqa: E402
from sim.jsonio import atomic_write_json  # noqa: E402
from sim.truss import load_truss  # noqa: E402

SEED = 20261213
SMALL_CHANNELS = np.array([0, 1, 2, 2, -1, 0, 1, 2, 2, 2, 2, 0, 1])
"""A buildable, mirror-symmetric channel map of examples/small.json (channels 0 <-> 1, 2)."""
TASK = "forward"
CONFIG = EnvConfig(control_period_s=1.0, episode_seconds=6.0, randomize=True)
GOLDEN_ROWS = 48


def rollout_observations(truss, seed: int, steps: int) -> np.ndarray:
    """Observations (steps * 8, D) of 8 envs taking random actions."""
    rng = np.random.default_rng(seed)
    env = TrussVecEnv(truss, SMALL_CHANNELS, get_task(TASK), 8, CONFIG, seed=seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps - 1):
        obs, *_ = env.step(rng.integers(0, 1 << truss.n_channels, 8))
        out.append(obs)
    return np.concatenate(out)


def main() -> None:
    truss = load_truss(ROOT / "examples" / "small.json")
    cmap = channel_map(truss, SMALL_CHANNELS)
    doc = _channels_doc(truss, cmap.channels, cmap.contraction)
    init, head = np.random.SeedSequence(SEED).spawn(2)
    obs_train = rollout_observations(truss, SEED + 1, 12)
    agent = Agent(obs_train.shape[1], 1 << truss.n_channels, 16, generator=torch_generator(init))
    layer_init(agent.actor[-1], 1.0, torch_generator(head))
    agent.obs_norm.update(torch.as_tensor(obs_train))
    obs = rollout_observations(truss, SEED + 2, GOLDEN_ROWS // 8)
    with torch.no_grad():
        logits = agent.logits(torch.as_tensor(obs)).numpy()
    top2 = np.sort(logits, axis=1)[:, -2:]
    assert (top2[:, 1] - top2[:, 0]).min() > 1e-3, "golden rows need a clear argmax"
    actions = logits.argmax(axis=1)
    out = Path(__file__).resolve().parent
    export_policy(
        agent.actor_with_norm,
        out / "small_policy.onnx",
        truss,
        doc,
        TASK,
        CONFIG.control_period_s,
        CONFIG.episode_seconds,
    )
    atomic_write_json(
        out / "small_policy_golden.json",
        {
            "format": "truss-policy-golden/1",
            "model": "small_policy.onnx",
            "truss": "examples/small.json",
            "task": TASK,
            "observations": obs.tolist(),
            "logits": logits.tolist(),
            "actions": actions.tolist(),
            "valves": ((actions[:, None] >> np.arange(truss.n_channels)) & 1).tolist(),
        },
        indent=None,
    )
    print(f"wrote {out / 'small_policy.onnx'} and {out / 'small_policy_golden.json'}")


if __name__ == "__main__":
    main()
