"""Reach -> Manipulate thresholds: the tool-centre-to-object distance below which a task's
Manipulate region starts, one per v3 env, in one table.

`calibrate(name)` chose each entry: the smallest candidate distance that the scripted expert
enters in every one of `EPISODES` seeded episodes and never leaves again before the episode
ends (no backward switch Manipulate -> Reach under the expert). Where no candidate passes (the
object moves away from the tool centre while the expert works it, as door-close's door, or
there is no object to reach, as in reach),
the entry is `FALLBACK`; those tasks still build and run, with backward switches. The table
was printed by `python -m btbench.tasks.metaworld.thresholds` (metaworld 3.1.1).
"""

from __future__ import annotations

import numpy as np

from btbench.tasks.metaworld.env import ENV_NAMES, MetaWorldEnv, tcp_to_object
from btbench.tasks.metaworld.scripted import Expert, expert_episode

CANDIDATES = (0.03, 0.05, 0.08, 0.10, 0.12, 0.15, 0.20, 0.25)
FALLBACK = 0.10
EPISODES = 10

# `calibrate` printed these (metaworld 3.1.1, seeds 0-9). No candidate passed for door-close,
# door-lock, reach and reach-wall (v3), which take FALLBACK.
THRESHOLDS: dict[str, float] = {
    "assembly-v3": 0.03,
    "basketball-v3": 0.03,
    "bin-picking-v3": 0.03,
    "box-close-v3": 0.05,
    "button-press-topdown-v3": 0.03,
    "button-press-topdown-wall-v3": 0.08,
    "button-press-v3": 0.12,
    "button-press-wall-v3": 0.08,
    "coffee-button-v3": 0.15,
    "coffee-pull-v3": 0.03,
    "coffee-push-v3": 0.03,
    "dial-turn-v3": 0.08,
    "disassemble-v3": 0.03,
    "door-open-v3": 0.25,
    "door-unlock-v3": 0.2,
    "hand-insert-v3": 0.03,
    "drawer-close-v3": 0.25,
    "drawer-open-v3": 0.1,
    "faucet-open-v3": 0.08,
    "faucet-close-v3": 0.08,
    "hammer-v3": 0.05,
    "handle-press-side-v3": 0.15,
    "handle-press-v3": 0.08,
    "handle-pull-side-v3": 0.03,
    "handle-pull-v3": 0.1,
    "lever-pull-v3": 0.2,
    "pick-place-wall-v3": 0.03,
    "pick-out-of-hole-v3": 0.03,
    "pick-place-v3": 0.03,
    "plate-slide-v3": 0.08,
    "plate-slide-side-v3": 0.08,
    "plate-slide-back-v3": 0.1,
    "plate-slide-back-side-v3": 0.03,
    "peg-insert-side-v3": 0.03,
    "peg-unplug-side-v3": 0.05,
    "soccer-v3": 0.2,
    "stick-push-v3": 0.03,
    "stick-pull-v3": 0.05,
    "push-v3": 0.03,
    "push-wall-v3": 0.03,
    "push-back-v3": 0.1,
    "shelf-place-v3": 0.05,
    "sweep-into-v3": 0.03,
    "sweep-v3": 0.03,
    "window-open-v3": 0.2,
    "window-close-v3": 0.15,
}


def stays_inside(distances: np.ndarray, threshold: float) -> bool:
    inside = np.flatnonzero(distances < threshold)
    return inside.size > 0 and bool((distances[inside[0] :] < threshold).all())


def calibrate(name: str, episodes: int = EPISODES) -> float | None:
    env, expert = MetaWorldEnv(name), Expert(name)
    runs = [tcp_to_object(expert_episode(env, expert, seed)[0]) for seed in range(episodes)]
    for threshold in CANDIDATES:
        if all(stays_inside(d, threshold) for d in runs):
            return threshold
    return None


def threshold(name: str) -> float:
    return THRESHOLDS.get(name, FALLBACK)


if __name__ == "__main__":
    for env_name in ENV_NAMES:
        print(f'    "{env_name}": {calibrate(env_name)},', flush=True)
