"""A batched core (btbench.sb3.vec_env.BatchVecEnv's protocol: arrays in, arrays out, no
automatic reset) over a list of single-episode gymnasium envs stepped in turn, for tasks whose
physics has no batched path (Meta-World, PointMaze). Slot i reset with seed k plays exactly
the episode of `envs[i].reset(seed=k)`."""

from __future__ import annotations

from typing import Any

import numpy as np


class EnvListBatch:
    """`envs` side by side; a finished slot is not stepped again until it is reset."""

    def __init__(self, envs: list[Any]) -> None:
        self.n = len(envs)
        self.envs = envs
        self.observation_space = envs[0].observation_space
        self.action_space = envs[0].action_space
        self._obs = np.zeros((self.n, *self.observation_space.shape), dtype=np.float32)
        self._ended = np.zeros(self.n, dtype=bool)

    @property
    def steps(self) -> np.ndarray:
        return np.array([env.steps for env in self.envs])

    def reset(self, slots: np.ndarray, seeds: list[int | None] | None = None) -> np.ndarray:
        for k, i in enumerate(np.asarray(slots, dtype=np.int64)):
            seed = None if seeds is None else seeds[k]
            self._obs[i] = self.envs[i].reset(seed=seed)[0]
            self._ended[i] = False
        return self.observe()

    def observe(self) -> np.ndarray:
        return self._obs.copy()

    def step_each(self, actions: np.ndarray) -> tuple[np.ndarray, ...]:
        """Step every live slot: (reward, terminated, truncated, {slot: info})."""
        reward = np.zeros(self.n)
        terminated = np.zeros(self.n, dtype=bool)
        truncated = np.zeros(self.n, dtype=bool)
        infos = {}
        for i in np.flatnonzero(~self._ended):
            obs, reward[i], terminated[i], truncated[i], infos[i] = self.envs[i].step(actions[i])
            self._obs[i] = obs
        self._ended |= terminated | truncated
        return reward, terminated, truncated, infos
