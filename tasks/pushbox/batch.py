"""Many push-box episodes stepped at once: physics by `mujoco.rollout` (a C loop over states,
bitwise equal to `mj_step`), observations and rewards by the numpy functions of `env.py`.

Each slot has its own random stream; reset with a seed, slot i draws exactly the layout that
`PushBoxEnv.reset(seed=...)` draws, so the same seed gives the same episode on both paths.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.utils import seeding
from mujoco import rollout

from btbench.tasks.pushbox.env import (
    AGENT,
    BOX,
    CONFIG,
    POSITIONS,
    PushBoxConfig,
    distance_to_goal,
    observe,
    outcome,
)

SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


class PushBoxBatch:
    """`n` independent push-box episodes; arrays in, arrays out, no automatic reset."""

    def __init__(self, n: int, config: PushBoxConfig = CONFIG) -> None:
        self.n = n
        self.config = config
        self.model = mujoco.MjModel.from_xml_string(config.xml())
        self._data = mujoco.MjData(self.model)
        self._rollout = rollout.Rollout(nthread=0)
        self.frame_skip = config.frame_skip
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(8,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        size = mujoco.mj_stateSize(self.model, SPEC)
        mujoco.mj_resetData(self.model, self._data)
        blank = np.empty(size)
        mujoco.mj_getState(self.model, self._data, blank, SPEC)
        self.state = np.tile(blank, (n, 1))
        self._blank = blank
        self._qpos = slice(1, 1 + self.model.nq)  # FULLPHYSICS: time, qpos, qvel, ...
        self._qvel = slice(1 + self.model.nq, 1 + self.model.nq + self.model.nv)
        self._out = np.empty((n, self.frame_skip, size))
        self.goal = np.zeros((n, 4))
        self.distance = np.zeros(n)
        self.start_distance = np.ones(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self._rngs = [seeding.np_random(None)[0] for _ in range(n)]

    # A training snapshot (btbench.sb3.snapshot) pickles the batch: its state is all in arrays
    # and random streams; the MuJoCo model, scratch data and rollout runner are rebuilt, and
    # the physics goes on bitwise as it would have (every step starts from `state`).
    resumable = True

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("model", "_data", "_rollout")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.model = mujoco.MjModel.from_xml_string(self.config.xml())
        self._data = mujoco.MjData(self.model)
        self._rollout = rollout.Rollout(nthread=0)

    @property
    def qpos(self) -> np.ndarray:
        return self.state[:, self._qpos]

    @property
    def qvel(self) -> np.ndarray:
        return self.state[:, self._qvel]

    def reset(self, slots: np.ndarray, seeds: list[int | None] | None = None) -> np.ndarray:
        """Start new episodes in `slots`; a seed restarts that slot's random stream."""
        slots = np.asarray(slots, dtype=np.int64)
        for k, i in enumerate(slots):
            if seeds is not None and seeds[k] is not None:
                self._rngs[i] = seeding.np_random(seeds[k])[0]
            layout = self.config.layouts(self._rngs[i], 1)
            self.state[i] = self._blank
            self.state[i, self._qpos][AGENT] = layout["agent"][0]
            self.state[i, self._qpos][BOX] = layout["box"][0]
            self.goal[i] = layout["goal"][0]
        self.distance[slots] = distance_to_goal(self.qpos[slots][:, BOX], self.goal[slots])
        self.start_distance[slots] = self.distance[slots]
        self.steps[slots] = 0
        return self.observe()

    def place(
        self, slots: np.ndarray, agent: np.ndarray, box: np.ndarray, velocity=None
    ) -> np.ndarray:
        """Put agents and boxes at given positions (at rest unless `velocity` is given) and
        restart the progress measure from there; returns the observations."""
        slots = np.asarray(slots, dtype=np.int64)
        qpos, qvel = self.qpos, self.qvel
        qpos[slots] = 0.0  # a rotating box (v1) starts square to the axes
        qpos[slots, POSITIONS] = np.concatenate([np.atleast_2d(agent), np.atleast_2d(box)], axis=1)
        qvel[slots] = 0.0
        if velocity is not None:
            qvel[slots, AGENT] = velocity
        self.state[slots, self._qpos] = qpos[slots]
        self.state[slots, self._qvel] = qvel[slots]
        self.distance[slots] = distance_to_goal(qpos[slots][:, BOX], self.goal[slots])
        self.start_distance[slots] = np.maximum(self.distance[slots], 1e-6)
        return self.observe()

    def observe(self) -> np.ndarray:
        return observe(self.qpos, self.qvel, self.goal, self.config)

    def step(self, actions: np.ndarray):
        """One control step of every slot: (obs, reward, terminated, truncated, info arrays)."""
        control = np.repeat(np.clip(actions, -1.0, 1.0)[:, None, :], self.frame_skip, axis=1)
        self._rollout.rollout(self.model, [self._data], self.state, control, state=self._out)
        self.state[:] = self._out[:, -1]
        result, self.distance = outcome(
            self.qpos, self.distance, self.start_distance, self.goal, self.config
        )
        self.steps += 1
        terminated = result.success | result.failure
        truncated = ~terminated & (self.steps >= self.config.time_limit)
        info = {
            "progress": result.progress,
            "is_success": result.success,
            "failure": result.failure,
        }
        return self.observe(), result.reward, terminated, truncated, info
