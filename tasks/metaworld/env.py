"""One Meta-World v3 environment as the full MDP P0 of a btbench task, and a batch of them.

What this adapter changes about metaworld 3.1.1 (LIBRARY-FACTS, Meta-World), and why:
- layouts: every reset draws a fresh object / goal layout (`rand_vec`) from the env's own
  random stream; `reset(seed=k)` restarts that stream (metaworld ignores `reset(seed=...)`, and
  MT1 cycles through 50 fixed layouts), so the same seed gives the same episode;
- observation space: the declared one has zero-width bounds on the goal (36:39); we use the
  env's `sawyer_observation_space`, as float32;
- episodes end on success (`info["success"]`, terminated) or at `time_limit` steps (truncated);
  Meta-World itself never terminates, but the paper's P0 ends where the BT root stops;
- reward: Meta-World's own ('v2', dense, 0..10 per step) is the global reward of the task
  ("accumulated reward"); `info["progress"]` is its change divided by 10 (a potential-based
  progress term, the counterpart of push-box's Delta_dist) and `info["reach_progress"]` the
  decrease of the tool-centre-to-object distance divided by its start value, for the region
  rewards;
- speed: the gripper-contact check of the v3 rewards (`touching_object`, in push, pick-place
  and 12 more) loops in Python over every contact of the step, twice: about 670 us of a push-v3
  step's 1.4 ms. `MetaWorldEnv` replaces it by `touching_object` below, which picks the same
  contacts with array masks and sums their forces in the same order, so its answer is the same
  bit for bit (tests/test_metaworld.py) at about 50 us.
"""

from __future__ import annotations

import functools
import warnings
import weakref
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

with warnings.catch_warnings():  # metaworld warns about gymnasium APIs at import
    warnings.simplefilter("ignore")
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS, ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

from btbench.env_batch import EnvListBatch
from btbench.errors import SpecError

ENV_NAMES: tuple[str, ...] = tuple(ALL_V3_ENVIRONMENTS)
TCP_OFFSET = np.array([0.0, 0.0, 0.045])  # the tool centre is this far below the hand
REWARD_VERSION = "v2"  # metaworld 3.1.1's default: dense, bounded 0..10
REWARD_SCALE = 10.0  # progress = change of the reward / REWARD_SCALE (0..1 potential)


@dataclass(frozen=True)
class MetaWorldConfig:
    """Episode settings shared by every Meta-World task of the suite."""

    time_limit: int = 200  # control steps; the scripted experts finish in 45-110 on our tasks
    failure: bool = False  # Meta-World has no failure states: failure is always False


CONFIG = MetaWorldConfig()


def check_name(name: str) -> str:
    if name not in ENV_NAMES:
        raise SpecError(f"unknown Meta-World v3 env {name!r}; known: {', '.join(ENV_NAMES)}")
    return name


def _make_raw(name: str, render_mode: str | None = None) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cls = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[check_name(name) + "-goal-observable"]
        env = cls(render_mode=render_mode)
    if env.reward_function_version != REWARD_VERSION:
        raise SpecError(
            f"{name}: metaworld gives reward version {env.reward_function_version!r}, "
            f"btbench's global reward is {REWARD_VERSION!r}"
        )
    env._freeze_rand_vec = False  # fresh layout on every reset ...
    env.seeded_rand_vec = True  # ... drawn from env.np_random, which `seed` restarts
    env.seed(0)
    return env


def touching_object(env: Any, object_geom_id: int) -> bool:
    """metaworld 3.1.1's `SawyerXYZEnv.touching_object`: both gripper pads push on the object
    (positive summed contact force on each), with its contacts picked by masks over the contact
    arrays instead of a Python loop over every contact. The forces of each pad are summed as
    metaworld sums them (Python `sum` over the same contacts in the same order), so the
    answer is the same bit for bit."""
    data = env.data
    contact = data.contact
    geom1, geom2 = contact.geom1, contact.geom2
    on_object = (geom1 == object_geom_id) | (geom2 == object_geom_id)
    forces = []
    for pad in ("leftpad_geom", "rightpad_geom"):
        pad_id = data.geom(pad).id
        picked = np.flatnonzero(on_object & ((geom1 == pad_id) | (geom2 == pad_id)))
        forces.append(sum(data.efc_force[contact.efc_address[i]] for i in picked))
    return forces[0] > 0 and forces[1] > 0


class MetaWorldEnv(gym.Env):
    """`btbench/MetaWorld-v0`: a v3 env with reproducible fresh layouts, success termination
    and a time limit. Exposes `model`, `data` and `frame_skip` like gymnasium's MujocoEnv."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        env_name: str = "push-v3",
        config: MetaWorldConfig = CONFIG,
        render_mode: str | None = None,
    ) -> None:
        self.env_name = env_name
        self.config = config
        self.render_mode = render_mode
        self.raw = _make_raw(env_name, render_mode)
        # Bound through a weak proxy: a bound method would make the env a reference cycle,
        # which only the cyclic collector frees (about 20 MB an env left behind each time).
        self.raw.touching_object = functools.partial(touching_object, weakref.proxy(self.raw))
        self.model, self.data = self.raw.model, self.raw.data
        self.frame_skip = self.raw.frame_skip
        space = self.raw.sawyer_observation_space  # the declared space's goal bounds are empty
        self.observation_space = gym.spaces.Box(
            space.low.astype(np.float32), space.high.astype(np.float32), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.steps = 0
        self._potential = 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.raw.seed(seed)
        obs, _ = self.raw.reset()
        self.steps = 0
        # The reward of the start state (with a zero action) starts the progress measure.
        reward, _ = self.raw.evaluate_state(obs, np.zeros(4, dtype=np.float32))
        self._potential = float(reward) / REWARD_SCALE
        self._reach = self._reach_start = max(float(tcp_to_object(obs[None])[0]), 1e-3)
        return obs.astype(np.float32), {}

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        obs, reward, _, _, raw_info = self.raw.step(action)
        self.steps += 1
        potential = float(reward) / REWARD_SCALE
        reach = float(tcp_to_object(obs[None])[0])
        success = bool(raw_info["success"])
        info = {
            "progress": potential - self._potential,
            "reach_progress": (self._reach - reach) / self._reach_start,
            "is_success": success,
            "failure": self.config.failure,
        }
        self._potential, self._reach = potential, reach
        truncated = not success and self.steps >= self.config.time_limit
        return obs.astype(np.float32), float(reward), success, truncated, info

    def render(self):
        return self.raw.render()

    def close(self) -> None:
        self.raw.close()


class MetaWorldBatch(EnvListBatch):
    """`n` Meta-World episodes, one env per slot, stepped in turn (btbench.env_batch). Slot i
    reset with seed k plays exactly the episode of `MetaWorldEnv.reset(seed=k)`."""

    def __init__(self, n: int, env_name: str, config: MetaWorldConfig = CONFIG) -> None:
        super().__init__([MetaWorldEnv(env_name, config) for _ in range(n)])

    def step(self, actions: np.ndarray):
        reward, terminated, truncated, infos = self.step_each(actions)
        progress, reach = np.zeros(self.n), np.zeros(self.n)
        success = np.zeros(self.n, dtype=bool)
        for i, info in infos.items():
            progress[i], reach[i] = info["progress"], info["reach_progress"]
            success[i] = info["is_success"]
        info = {
            "progress": progress,
            "reach_progress": reach,
            "is_success": success,
            "failure": np.zeros(self.n, bool),
        }
        return self.observe(), reward, terminated, truncated, info


def tcp(obs: np.ndarray) -> np.ndarray:
    """(N, 3) tool-centre positions read from observations (hand 0:3 minus the offset)."""
    return obs[:, 0:3] - TCP_OFFSET


def tcp_to_object(obs: np.ndarray) -> np.ndarray:
    """(N,) distance from the tool centre to the object (observation 4:7)."""
    return np.linalg.norm(tcp(obs) - obs[:, 4:7], axis=1)
