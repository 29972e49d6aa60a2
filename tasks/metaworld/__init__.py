"""Meta-World v3 tasks: every v3 env as a two-region BT (Reach -> Manipulate), and hand-designed
multi-stage BTs for push-v3, pick-place-v3 and drawer-open-v3.

Regions read positions from the observation (hand 0:3, gripper opening 3, object 4:7, goal
36:39; the tool centre is 0.045 m below the hand), never from info["near_object"] or
info["grasp_success"], whose meanings differ between tasks. Success is info["success"]; the
global reward is Meta-World's own ('v2'). Region rewards follow push-box's Table I pattern:
the step cost plus a progress term (Reach: the decrease of the tool-centre-to-object distance
over its start value; later regions: the change of Meta-World's reward / 10), +1 on success;
a forward crossing adds the local completion reward (local) or gamma * v_next(s')
(vf-chained), a backward crossing the failure reward.

Importing this module registers `btbench/MetaWorld-v0` (kwarg `env_name`) with gymnasium.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import gymnasium as gym
import numpy as np

from btbench.bt import BT, Action, Condition, Fallback, Sequence
from btbench.task import EnvGivenController, EnvTask
from btbench.tasks.metaworld.env import (
    CONFIG,
    ENV_NAMES,
    MetaWorldBatch,
    MetaWorldConfig,
    MetaWorldEnv,
    check_name,
    tcp_to_object,
)
from btbench.tasks.metaworld.scripted import DegradedExpert, Expert, expert_episode
from btbench.tasks.metaworld.thresholds import threshold
from btbench.tasks.pushbox.env import STEP_COST  # Table I's per-step reward

ENV_ID = "btbench/MetaWorld-v0"
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="btbench.tasks.metaworld.env:MetaWorldEnv")

GRASP_DISTANCE = 0.02  # m: object within this of the tool centre ...
GRASP_OPENING = 0.6  # ... and the gripper opening (obs 3: 1 open) below this: held
PROBE_LAYOUTS = 20  # probe states: the expert's episodes on this many layouts ...
PROBE_STATES = 30  # ... this many states of each, evenly spaced in time
PROBE_SEED = 2_000_000
EVAL_SLOTS = 32  # Meta-World envs are heavy: evaluate this many episodes at a time


def _reach_reward(info: dict[str, np.ndarray]) -> np.ndarray:
    """Reach: the step cost plus the normalised decrease of the distance to the object (as
    push-box's Delta_dist; Meta-World's own reward barely rewards reaching in push-v3)."""
    return STEP_COST + info["reach_progress"]


def _region_reward(info: dict[str, np.ndarray]) -> np.ndarray:
    """Every later region: the step cost plus the change of Meta-World's reward / 10."""
    return STEP_COST + info["progress"]


def _single_reward(info: dict[str, np.ndarray]) -> np.ndarray:
    """The single policy's reward: the regions' pattern over the whole task."""
    return STEP_COST + info["progress"] + 1.0 * info["is_success"]


def near_object(env_name: str) -> Condition:
    limit = threshold(env_name)
    return Condition("near object", lambda obs: tcp_to_object(obs) < limit)


def held(obs: np.ndarray) -> np.ndarray:
    """The object is between the closed fingers (pick-place's Grasp -> Place boundary)."""
    return (tcp_to_object(obs) < GRASP_DISTANCE) & (obs[:, 3] < GRASP_OPENING)


@cache
def probe_observations(env_name: str, config: MetaWorldConfig = CONFIG) -> np.ndarray:
    """States of the scripted expert's episodes on `PROBE_LAYOUTS` fixed layouts, in equal
    groups per layout (the value distance's CI is over layouts)."""
    env, expert = MetaWorldEnv(env_name, config), Expert(env_name)
    states = []
    for k in range(PROBE_LAYOUTS):
        episode, _ = expert_episode(env, expert, PROBE_SEED + k)
        pick = np.linspace(0, len(episode) - 1, PROBE_STATES).round().astype(int)
        states.append(episode[pick])
    return np.concatenate(states).astype(np.float32)


def _given(env_name: str, regions: tuple[str, ...]) -> dict[str, EnvGivenController]:
    """`scripted-<region>` and `degraded-<region>` for every region of the task; `scripted`
    and `degraded` alone name the last region's (the manipulation, as Push (Manual))."""
    expert, degraded = Expert(env_name), DegradedExpert(env_name)
    noisy = f"that expert plus action noise (std {degraded.noise})"
    out = {}
    for region in regions:
        for prefix, act, what in (
            ("scripted", expert, f"the metaworld.policies expert for {env_name}"),
            ("degraded", degraded, noisy),
        ):
            controller = EnvGivenController(region, act, f"{what}, in {region!r}")
            out[f"{prefix}-{region.replace(' ', '-')}"] = controller
            if region == regions[-1]:
                out[prefix] = controller
    return out


def _task(
    name: str,
    env_name: str,
    description: str,
    bt: BT,
    regions: tuple[str, ...],
    boundary_distance: Callable[[int, np.ndarray], np.ndarray] | None,
    config: MetaWorldConfig,
) -> EnvTask:
    return EnvTask(
        name=name,
        description=description,
        env_id=ENV_ID,
        make_batch=lambda n: MetaWorldBatch(n, env_name, config),
        bt=bt,
        region_order=regions,
        region_rewards={r: _reach_reward if r == "reach" else _region_reward for r in regions},
        probe_observations=lambda: probe_observations(env_name, config),
        probe_layouts=PROBE_LAYOUTS,
        training_reward=_single_reward,
        given_controllers=_given(env_name, regions),
        boundary_distance=boundary_distance,
        eval_slots=EVAL_SLOTS,
        env_kwargs={"env_name": env_name},
    )


def _reach_then(
    name: str, env_name: str, second: str, description: str, config: MetaWorldConfig
) -> EnvTask:
    """Reach while the tool centre is at least the task's threshold from the object, then
    `second`."""
    limit = threshold(env_name)
    bt = BT(Sequence(Fallback(near_object(env_name), Action("reach")), Action(second)))
    return _task(
        name,
        env_name,
        f"{description} (tool centre within {limit} m)",
        bt,
        ("reach", second),
        lambda region, obs: tcp_to_object(obs) - limit,
        config,
    )


def two_region(env_name: str, config: MetaWorldConfig = CONFIG) -> EnvTask:
    """Any v3 env: Reach while the tool centre is far from the object, then Manipulate."""
    check_name(env_name)  # at task construction, not only when an env is built
    description = f"Meta-World {env_name}: Reach -> Manipulate"
    return _reach_then(f"metaworld:{env_name}", env_name, "manipulate", description, config)


two_region.variants = ENV_NAMES  # the `metaworld` task family: tasks `metaworld:<env name>`


def push(config: MetaWorldConfig = CONFIG) -> EnvTask:
    """push-v3: Reach the puck, then Push it to the goal."""
    description = "Meta-World push-v3: Reach -> Push"
    return _reach_then("metaworld-push", "push-v3", "push", description, config)


def pick_place(config: MetaWorldConfig = CONFIG) -> EnvTask:
    """pick-place-v3: Reach the puck, Grasp it, Place it at the goal (three regions, so a
    preference must cross two boundaries)."""
    limit = threshold("pick-place-v3")
    held_condition = Condition("holding object", held)
    bt = BT(
        Sequence(
            Fallback(near_object("pick-place-v3"), Action("reach")),
            Fallback(held_condition, Action("grasp")),
            Action("place"),
        )
    )

    def boundary_distance(region: int, obs: np.ndarray) -> np.ndarray:
        distance = tcp_to_object(obs)
        return distance - (limit if region == 0 else GRASP_DISTANCE)

    return _task(
        "metaworld-pick-place",
        "pick-place-v3",
        "Meta-World pick-place-v3: Reach -> Grasp -> Place",
        bt,
        ("reach", "grasp", "place"),
        boundary_distance,
        config,
    )


def drawer_open(config: MetaWorldConfig = CONFIG) -> EnvTask:
    """drawer-open-v3 (articulated): Reach the handle, then Pull the drawer open."""
    description = "Meta-World drawer-open-v3 (articulated): Reach -> Pull"
    return _reach_then("metaworld-drawer-open", "drawer-open-v3", "pull", description, config)


__all__ = ["ENV_ID", "MetaWorldEnv", "drawer_open", "held", "pick_place", "push", "two_region"]
