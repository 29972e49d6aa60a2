"""An SB3 VecEnv over a batched task core (arrays in, arrays out), with SB3's auto-reset."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv


class BatchVecEnv(VecEnv):
    """Steps all slots of `core` at once. `core` needs n, observation_space, action_space,
    reset(slots, seeds) -> obs and step(actions) -> (obs, reward, terminated, truncated, info).

    Like DummyVecEnv, a finished slot is reset at once; its last observation is in
    info["terminal_observation"] and a time-out sets info["TimeLimit.truncated"].
    """

    def __init__(self, core: Any, seed: int | None = None) -> None:
        self.core = core
        super().__init__(core.n, core.observation_space, core.action_space)
        self._seeds: list[int | None] = (
            [None] * core.n if seed is None else [seed + i for i in range(core.n)]
        )
        self._actions = np.zeros((core.n, *core.action_space.shape), dtype=np.float32)

    def reset(self) -> np.ndarray:
        obs = self.core.reset(np.arange(self.num_envs), self._seeds)
        self._seeds = [None] * self.num_envs
        return obs

    def seed(self, seed: int | None = None) -> list[int | None]:
        self._seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        return self._seeds

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.core.step(self._actions)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [
            {key: value[i] for key, value in info.items()} for i in range(self.num_envs)
        ]
        finished = np.flatnonzero(done)
        if finished.size:
            for i in finished:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            obs = self.core.reset(finished)
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """Attributes of the core, shared by all slots (None where it has none, as render_mode)."""
        return [getattr(self.core, attr_name, None)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.core, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        return [getattr(self.core, method_name)(*args, **kwargs)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)
