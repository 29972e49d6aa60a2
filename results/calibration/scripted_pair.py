"""The scripted pair on push-box scenes, without learning (calibration sections 9 and 11 of
results/calibration/pushbox-v1.md): a straight full-force Move To until the Push region, then
the manual push. Prints, per scene, the pair's success rate, its success duration in the
paper's 50 Hz steps (mean +- sd, median), the speed at which the straight Move To enters
the Push region (median, 10th percentile, share above 90% of the agent's top speed) and how far
the box turns in an episode (median of each episode's largest |yaw| from its start, radians).

    python results/calibration/scripted_pair.py [--layouts 400] [--trial "half_size=2.0" ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from btbench.tasks.pushbox import near_box
from btbench.tasks.pushbox.batch import PushBoxBatch
from btbench.tasks.pushbox.env import PushBoxConfig
from btbench.tasks.pushbox.manual import push_manual
from btbench.tasks.pushbox.v1 import V1, v1_trial_config


def scripted_pair(config: PushBoxConfig, layouts: int) -> dict[str, float]:
    """Success %, success duration (paper steps), Move To's arrival speed and the box's turn
    over `layouts`."""
    batch = PushBoxBatch(layouts, config)
    obs = batch.reset(np.arange(layouts), list(range(layouts)))
    ended = np.zeros(layouts, dtype=bool)
    arrival = np.full(layouts, np.nan)
    turns = config.box_rotates  # a box without its yaw joint has 4 qpos entries
    start_yaw, turn = (batch.qpos[:, 4].copy() if turns else None), np.zeros(layouts)
    lengths = []
    for _ in range(config.time_limit):
        far = ~near_box(obs, config)
        action = push_manual(obs, config)
        towards = obs[:, 6:8] / np.maximum(np.linalg.norm(obs[:, 6:8], axis=1, keepdims=True), 1e-9)
        action[far] = towards[far]
        obs, _, terminated, truncated, info = batch.step(action.astype(np.float32))
        entered = np.isnan(arrival) & near_box(obs, config) & ~ended
        arrival[entered] = np.linalg.norm(batch.qvel[entered, 0:2], axis=1)
        if turns:
            yaw = np.abs(batch.qpos[~ended, 4] - start_yaw[~ended])
            turn[~ended] = np.maximum(turn[~ended], yaw)
        for i in np.flatnonzero((terminated | truncated) & ~ended):
            ended[i] = True
            if info["is_success"][i]:
                lengths.append(batch.steps[i] * config.paper_steps_per_step)
        if ended.all():
            break
    top = config.force_scale / config.agent_damping
    speeds = arrival[~np.isnan(arrival)]
    return {
        "success %": round(100 * len(lengths) / layouts, 1),
        "duration mean": round(float(np.mean(lengths)), 0),
        "duration sd": round(float(np.std(lengths)), 0),
        "duration median": round(float(np.median(lengths)), 0),
        "arrival median m/s": round(float(np.median(speeds)), 2),
        "arrival p10 m/s": round(float(np.percentile(speeds, 10)), 2),
        "arrival > 90% top, %": round(100 * float(np.mean(speeds > 0.9 * top)), 1),
        "box turn median rad": round(float(np.median(turn)), 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=400)
    parser.add_argument("--trial", nargs="*", default=["half_size=2.0", "half_size=1.5"])
    args = parser.parse_args()
    scenes = {"v1": V1} | {f"v1 {t}": v1_trial_config(t) for t in args.trial}
    for name, config in scenes.items():
        print(f"{name:<48} {scripted_pair(config, args.layouts)}")


if __name__ == "__main__":
    main()
