"""What a Push policy that has learned nothing yet meets on a push-box scene (calibration
section 8 of results/calibration/pushbox-v1.md): a straight full-force Move To (what Move To
(Local) learns first) until the Push region, then zero-mean Gaussian actions of a given std
(an untrained PPO policy's mean is about 0). Prints, over N layouts, how Push's episodes end:
a backward crossing out of the Push region, a success, a failure (off the plane) or the time
limit, and how many of them moved the box.

    python results/calibration/random_push.py [--layouts 2000] [--std 0.37 0.2]
        [--trial "agent_damping=4" ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from btbench.tasks.pushbox import near_box
from btbench.tasks.pushbox.batch import PushBoxBatch
from btbench.tasks.pushbox.env import CONFIG, PushBoxConfig
from btbench.tasks.pushbox.v1 import V1, v1_trial_config


def push_outcomes(config: PushBoxConfig, std: float, layouts: int, seed: int = 0) -> dict:
    """Percentages of Push episodes by how they end, and of those in which the box moved."""
    batch = PushBoxBatch(layouts, config)
    obs = batch.reset(np.arange(layouts), list(range(layouts)))
    rng = np.random.default_rng(seed)
    # 0: Move To, 1: Push, 2: Push's episode ended (or the whole episode did).
    phase = np.where(near_box(obs, config), 1, 0)
    ends = dict.fromkeys(("backward", "success", "failure", "time-out"), 0)
    moved = np.zeros(layouts, dtype=bool)
    for t in range(config.time_limit):
        towards = obs[:, 6:8] / np.maximum(np.linalg.norm(obs[:, 6:8], axis=1, keepdims=True), 1e-9)
        pushing = phase == 1
        actions = towards.copy()
        actions[pushing] = rng.normal(0.0, std, (int(pushing.sum()), 2))
        box = batch.qpos[:, 2:4].copy()
        obs, reward, terminated, _, _ = batch.step(np.clip(actions, -1, 1).astype(np.float32))
        moved |= pushing & (np.linalg.norm(batch.qpos[:, 2:4] - box, axis=1) > 1e-6)
        live = phase < 2
        near = near_box(obs, config)
        phase[(phase == 0) & near & live & ~terminated] = 1
        back = pushing & ~near & ~terminated
        ends["backward"] += int(back.sum())
        ends["success"] += int((live & terminated & (reward > 0.5)).sum())
        ends["failure"] += int((live & terminated & (reward < -0.5)).sum())
        phase[back | (live & terminated)] = 2
        if t == config.time_limit - 1:
            ends["time-out"] += int((phase < 2).sum())
    out = {k: round(100 * v / layouts, 1) for k, v in ends.items()}
    out["box moved"] = round(100 * float(moved.mean()), 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=2000)
    parser.add_argument("--std", type=float, nargs="+", default=[0.37, 0.2])
    parser.add_argument(
        "--trial", nargs="*", default=["agent_damping=4", "box_side=0.6,start_gap=1.6"]
    )
    args = parser.parse_args()
    scenes = {"v0": CONFIG, "v1": V1} | {f"v1 {t}": v1_trial_config(t) for t in args.trial}
    for std in args.std:
        for name, config in scenes.items():
            print(f"std {std:<5} {name:<32} {push_outcomes(config, std, args.layouts)}")


if __name__ == "__main__":
    main()
