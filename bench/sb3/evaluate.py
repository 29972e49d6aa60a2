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
    """The BT-composed policy: each state's action comes from its region's controller, or,
    with `transits` (boundary i -> a transition controller, btbench.sb3.stream), from boundary
    i's transition controller for up to `steps` steps after a forward crossing into region
    i + 1, as in training.

    `predict` has SB3's signature, so SB3 tools (evaluate_policy) can run it; with transition
    controllers its `state` carries each episode's transition (pass `episode_start`); `value`
    is the value estimate of the region that contains each state (V_config of the metrics).
    """

    def __init__(
        self,
        controllers: dict,
        regions: Callable[[np.ndarray], np.ndarray],
        transits: dict | None = None,
        steps: int = 0,
    ) -> None:
        self.controllers = controllers
        self.regions = regions
        self.transits = transits or {}
        self.steps = steps

    def _split(self, obs: np.ndarray):
        return by_region(self.controllers, self.regions(obs))

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float32).reshape(-1, observation.shape[-1])
        shape = next(iter(self.controllers.values())).model.action_space.shape
        actions = np.zeros((len(obs), *shape), dtype=np.float32)
        if not self.transits:
            for pick, controller in self._split(obs):
                actions[pick] = controller.act(obs[pick], deterministic=deterministic)[0]
            return actions, None
        region = self.regions(obs)
        transit, left = self._advance(region, state, episode_start)
        acting = np.where(transit < 0, region, -2)  # -2: a transition controller acts
        for pick, controller in by_region(self.controllers, acting):
            actions[pick] = controller.act(obs[pick], deterministic=deterministic)[0]
        for pick, controller in by_region(self.transits, transit):
            actions[pick] = controller.act(obs[pick], deterministic=deterministic)[0]
        left[transit >= 0] -= 1
        return actions, (transit, left, region)

    def _advance(self, region: np.ndarray, state, episode_start) -> tuple[np.ndarray, ...]:
        """Each row's transition at this step (boundary, -1: none) and its steps left: a
        running one ends when it has acted `steps` steps or its state left region i + 1; a
        forward crossing, not made by a transition controller, into a region with one starts
        it (the stream's rules)."""
        n = len(region)
        if state is None:
            transit, left, prev = np.full(n, -1), np.zeros(n, dtype=np.int64), region.copy()
            start = np.ones(n, dtype=bool)
        else:
            transit, left, prev = (np.array(a) for a in state)
            start = np.zeros(n, dtype=bool)
        if episode_start is not None:
            start = np.asarray(episode_start, dtype=bool).reshape(n)
        transit[start], prev[start] = -1, region[start]
        going = transit >= 0
        transit[going & ((left <= 0) | (region != transit + 1))] = -1
        cross = ~going & ~start & (prev >= 0) & (region > prev)
        cross &= np.isin(region - 1, list(self.transits))
        transit[cross], left[cross] = region[cross] - 1, self.steps
        return transit, left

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
    start, state = np.ones(slots, dtype=bool), None  # episodes begun (a policy with a state)
    extras = getattr(core, "episode_extras", lambda slot: {})
    bar = tqdm(total=episodes, desc="evaluate", unit="episode", disable=not progress)
    while active.any():
        actions, state = policy.predict(obs, state, start, deterministic=True)
        start[:] = False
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
                start[i] = True
                next_episode += 1
            else:
                active[i] = False
        obs = core.observe()
    bar.close()
    return pd.DataFrame(rows).sort_values("episode").reset_index(drop=True)
