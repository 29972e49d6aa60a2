"""Split a push-box sweep's evaluation episodes by the side from which the agent starts
relative to the box and the goal (calibration section 9 of results/calibration/pushbox-v1.md):
behind the box (cos > 0.5 between agent->box and box->goal), beside it, or on the goal's side
(cos < -0.5), and print per run the share of episodes in which the box never moved (the
accumulated reward is exactly time_limit x step cost) and the success rate.

    python results/calibration/approach_side.py SWEEP [--task pushbox-v1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from btbench import registry
from btbench.suite import slug
from btbench.tasks.pushbox.env import goal_centres
from btbench.tasks.pushbox.v1 import V1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path)
    parser.add_argument("--task", default="pushbox-v1")
    args = parser.parse_args()
    task = registry.task(args.task)
    config = task.env_kwargs.get("config", V1)
    folder = args.sweep / slug(args.task)
    print(f"{'run':<44} {'':>10} behind  beside  goal side")
    for path in sorted(folder.glob("*/seed-*/episodes.parquet")):
        episodes = pd.read_parquet(path)
        n = len(episodes)
        core = task.make_batch(n)
        core.reset(np.arange(n), episodes.seed.astype(int).tolist())
        agent, box = core.qpos[:, 0:2], core.qpos[:, 2:4]
        to_box = (box - agent) / np.linalg.norm(box - agent, axis=1, keepdims=True)
        to_goal = goal_centres(core.goal) - box
        to_goal /= np.linalg.norm(to_goal, axis=1, keepdims=True)
        cos = (to_box * to_goal).sum(axis=1)
        sides = (cos > 0.5, np.abs(cos) <= 0.5, cos < -0.5)
        still_reward = config.time_limit * config.step_cost
        still = np.isclose(episodes.accumulated_reward.to_numpy(), still_reward, atol=1e-9)
        success = episodes.success.to_numpy()
        run = f"{path.parent.parent.name[:36]} {path.parent.name}"
        for label, values in (("box still %", still), ("success %", success)):
            shares = "  ".join(f"{100 * values[s].mean():6.1f}" for s in sides)
            print(f"{run:<44} {label:>10} {shares}")


if __name__ == "__main__":
    main()
