"""Whether a goto policy leans on its clock (docs/policies.md):

    python -m bench.goto_clock DIR [--goals N]        (DIR holds policy_goto.pt)

A host run of several waypoints keeps counting its control steps past the policy's episode,
so its progress input stays at 1 after 360 s. This plays the policy on `evaluate`'s held-out
goto episodes as trained, with its progress input pinned at 1 and at 0, and prints success
and the mean time to reach of each.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from codesign.design_folder import load_design
from codesign.env import EnvConfig
from codesign.goto import held_out_goal_episodes, play_goto
from codesign.policy_files import load_policy_file
from codesign.tasks import get_task
from codesign.worlds import GOAL_EVAL_WORLDS
from sim.observation import observation_layout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("design")
    ap.add_argument("--goals", type=int, default=GOAL_EVAL_WORLDS)
    args = ap.parse_args()
    design = load_design(args.design)
    task = get_task("goto")
    agent, meta = load_policy_file(design.folder / "policy_goto.pt", design, "goto")
    fields = {f["name"]: f for f in observation_layout(design.truss, goal=True)["fields"]}
    at = int(fields["progress"]["offset"])
    cfg = EnvConfig(
        control_period_s=meta["control_period_s"],
        episode_seconds=meta["episode_seconds"],
    )
    eps = held_out_goal_episodes(args.goals)
    for pinned in (None, 1.0, 0.0):

        def act(obs: np.ndarray, pinned: float | None = pinned) -> np.ndarray:
            o = np.array(obs, dtype=np.float32)
            if pinned is not None:
                o[:, at] = pinned
            return agent.act_deterministic(torch.as_tensor(o)).numpy()

        res = play_goto(design, task, cfg, eps, act)
        ok = res.success
        how = "as trained" if pinned is None else f"progress pinned at {pinned:g}"
        print(
            f"{how}: success {ok.mean():.0%} of {len(eps)} held-out goals, "
            f"mean time {res.time_s[ok].mean():.1f} s"
        )


if __name__ == "__main__":
    main()
