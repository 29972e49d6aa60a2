"""Evaluation of the composed BT policy: deterministic actions, many episodes at once.

Episode k starts from the layout of seed `seed + k` on every path (the batched evaluator here,
or SB3's `evaluate_policy` on the gymnasium env reset with that seed), so results can be
compared episode by episode.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import pandas as pd
from tqdm import tqdm


class ComposedPolicy:
    """The BT-composed policy: each state's action comes from its region's controller.

    `predict` has SB3's signature, so SB3 tools (evaluate_policy) can run it; `value` is the
    value estimate of the region that contains each state (V_config of the metrics).
    """

    def __init__(self, controllers: dict, regions: Callable[[np.ndarray], np.ndarray]) -> None:
        self.controllers = controllers
        self.regions = regions

    def _split(self, obs: np.ndarray):
        return by_region(self.controllers, self.regions(obs))

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float32).reshape(-1, observation.shape[-1])
        shape = next(iter(self.controllers.values())).model.action_space.shape
        actions = np.zeros((len(obs), *shape), dtype=np.float32)
        for pick, controller in self._split(obs):
            actions[pick] = controller.act(obs[pick], deterministic=deterministic)[0]
        return actions, None

    def value(self, obs: np.ndarray) -> np.ndarray:
        out = np.zeros(len(obs), dtype=np.float32)
        for pick, controller in self._split(obs):
            out[pick] = controller.value(obs[pick])
        return out


def by_region(controllers: dict, region: np.ndarray) -> Iterator[tuple[np.ndarray, object]]:
    """(rows, controller) for each region's controller that has rows in `region` (a region
    index per row)."""
    for r, controller in controllers.items():
        pick = np.flatnonzero(region == r)
        if pick.size:
            yield pick, controller


def evaluate(
    make_batch: Callable[[int], object],
    policy: ComposedPolicy,
    episodes: int,
    seed: int,
    slots: int = 500,
    progress: bool = False,
) -> pd.DataFrame:
    """One row per episode: seed, accumulated (global) reward, length, success, failure, and
    the task's own columns where its core has `episode_extras(slot)` (e.g. the exit taken)."""
    slots = min(slots, episodes)
    core = make_batch(slots)
    episode_of = np.arange(slots)
    obs = core.reset(np.arange(slots), [seed + k for k in range(slots)])
    next_episode = slots
    total = np.zeros(slots)
    rows = []
    active = np.ones(slots, dtype=bool)
    extras = getattr(core, "episode_extras", lambda slot: {})
    bar = tqdm(total=episodes, desc="evaluate", unit="episode", disable=not progress)
    while active.any():
        actions, _ = policy.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = core.step(actions)
        total += np.where(active, reward, 0.0)
        for i in np.flatnonzero(active & (terminated | truncated)):
            rows.append(
                {
                    "episode": int(episode_of[i]),
                    "seed": seed + int(episode_of[i]),
                    "accumulated_reward": float(total[i]),
                    "length": int(core.steps[i]),
                    "success": bool(info["is_success"][i]),
                    "failure": bool(info["failure"][i]),
                }
                | extras(i)
            )
            bar.update()
            total[i] = 0.0
            if next_episode < episodes:
                episode_of[i] = next_episode
                core.reset(np.array([i]), [seed + next_episode])
                next_episode += 1
            else:
                active[i] = False
        obs = core.observe()
    bar.close()
    return pd.DataFrame(rows).sort_values("episode").reset_index(drop=True)
