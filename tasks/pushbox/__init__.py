"""Push-box (the paper's Section V): Move To while far from the box, Push near it.

Importing this module registers `btbench/PushBox-v0` with gymnasium.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from btbench.bt import BT, Action, Condition, Fallback, Sequence
from btbench.task import EnvGivenController, EnvTask
from btbench.tasks.pushbox.batch import PushBoxBatch
from btbench.tasks.pushbox.env import (
    CONFIG,
    PushBoxConfig,
    PushBoxEnv,
    observe,
)
from btbench.tasks.pushbox.gates import GATES, GatesBatch, GatesConfig, exit_distance, in_pen
from btbench.tasks.pushbox.manual import noisy_move_to, push_manual
from btbench.tasks.pushbox.v1 import (
    V1,
    V1_SETTINGS,
    PushBoxV1Config,
    setting_value,
    v1_changes,
    v1_trial_config,
)

ENV_ID = "btbench/PushBox-v0"
V1_ENV_ID = "btbench/PushBox-v1"
GATES_ENV_ID = "btbench/PushBoxGates-v0"
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="btbench.tasks.pushbox.env:PushBoxEnv")
if V1_ENV_ID not in gym.registry:
    gym.register(id=V1_ENV_ID, entry_point="btbench.tasks.pushbox.v1:PushBoxV1Env")
if GATES_ENV_ID not in gym.registry:
    gym.register(id=GATES_ENV_ID, entry_point="btbench.tasks.pushbox.gates:PushBoxGatesEnv")

PROBE_LAYOUTS = 100  # paper Figure 10: 100 example states ...
PROBE_GRID = 25  # ... times 625 agent positions on a 25 x 25 grid, agent at rest


def near_box(obs: np.ndarray, config: PushBoxConfig = CONFIG) -> np.ndarray:
    """||p_agent - p_box|| < d, d = 2.5 x box side: the Push region (Omega_beta)."""
    return box_distance(obs, config) < 0.0


def push_bt(config: PushBoxConfig = CONFIG) -> BT:
    """Fallback(near box, Move To) then Push; the root never succeeds: the env ends episodes."""
    near = Condition("near box", lambda x: near_box(x, config))
    return BT(Sequence(Fallback(near, Action("move to")), Action("push")))


def gates_bt(config: GatesConfig = GATES) -> BT:
    """Leave Pen while in the pen, then push_bt's Move To / Push."""
    out = Condition("out of pen", lambda x: ~in_pen(x[:, 0:2] * config.half_size, config))
    near = Condition("near box", lambda x: near_box(x, config))
    return BT(
        Sequence(
            Fallback(out, Action("leave pen")), Fallback(near, Action("move to")), Action("push")
        )
    )


def _rewards(config: PushBoxConfig, *regions: str) -> dict[str, Callable]:
    """Table I's per-step rewards: the step cost for each of `regions`, plus Delta_dist in Push."""
    cost = config.step_cost

    def step_cost(info: dict[str, np.ndarray]) -> np.ndarray:
        return np.full(len(info["progress"]), cost)

    def push(info: dict[str, np.ndarray]) -> np.ndarray:
        return cost + info["progress"]

    return {**{region: step_cost for region in regions}, "push": push}


def box_distance(obs: np.ndarray, config: PushBoxConfig = CONFIG) -> np.ndarray:
    """||p_agent - p_box|| - d: how far Move To is from its exit into Push."""
    span = 2 * config.half_size
    return np.linalg.norm(obs[:, 6:8] * span, axis=1) - config.push_distance


def probe_observations(config: PushBoxConfig = CONFIG, seed: int = 12345) -> np.ndarray:
    """(100 * 625, 8) probe observations: box and goal from 100 layouts, agent at rest on a grid."""
    layouts = config.layouts(np.random.default_rng(seed), PROBE_LAYOUTS)
    edge = config.half_size - config.agent_margin
    xs = np.linspace(-edge, edge, PROBE_GRID)
    grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), axis=-1).reshape(-1, 2)
    n = len(grid)
    agent = np.tile(grid, (PROBE_LAYOUTS, 1))
    box = np.repeat(layouts["box"], n, axis=0)
    goal = np.repeat(layouts["goal"], n, axis=0)
    qpos = np.concatenate([agent, box], axis=1)
    return observe(qpos, np.zeros_like(qpos), goal, config)


# The paper's Table II (Unity ML-Agents PPO, 10,000 episodes): mean ± std, success rate %.
PAPER_TABLE2 = {
    "pi_A": ("1.39 ± 0.48", "248.02 ± 90.97", "171.12 ± 58.85", "95.20"),
    "pi_B": ("-0.07 ± 1.20", "237.88 ± 120.40", "148.31 ± 57.84", "39.59"),
    "pi_C": ("1.57 ± 0.18", "204.01 ± 56.21", "175.65 ± 45.15", "99.86"),
    "pi_D": ("1.40 ± 0.51", "275.67 ± 138.14", "280.56 ± 153.34", "96.69"),
    "pi_E": ("1.52 ± 0.17", "192.49 ± 56.41", "128.50 ± 80.01", "98.76"),
}
_COLUMNS = ("accumulated_reward", "success_duration", "failure_duration", "success_rate")


def pushbox(
    config: PushBoxConfig = CONFIG,
    name: str = "pushbox",
    env_id: str = ENV_ID,
    description: str = "MuJoCo push-box (Section V): Move To -> Push, Table I rewards",
    env_kwargs: dict | None = None,
    backward_reward: float | None = None,
    gamma: float = EnvTask.gamma,
) -> EnvTask:
    return EnvTask(
        name=name,
        description=description,
        env_id=env_id,
        make_batch=lambda n: PushBoxBatch(n, config),
        bt=push_bt(config),
        region_order=("move to", "push"),
        region_rewards=_rewards(config, "move to"),
        probe_observations=lambda: probe_observations(config),
        probe_layouts=PROBE_LAYOUTS,
        paper_table={k: dict(zip(_COLUMNS, v, strict=True)) for k, v in PAPER_TABLE2.items()},
        given_controllers=_given(config),
        boundary_distance=lambda region, obs: box_distance(obs, config),
        paper_steps_per_step=config.paper_steps_per_step,
        env_kwargs=env_kwargs or {},
        backward_reward=backward_reward,
        gamma=gamma,
    )


def pushbox_v1(
    config: PushBoxV1Config = V1,
    name: str = "pushbox-v1",
    backward_reward: float | None = None,
    gamma: float = EnvTask.gamma,
) -> EnvTask:
    """PushBox-v1 (btbench.tasks.pushbox.v1): the agent never starts near the box, the box
    rotates, a goal rectangle on a random edge, episodes about as long as the paper's."""
    changed = "" if config == V1 else f" with {v1_changes(config)}"
    if backward_reward is not None:
        changed += f", backward crossings {backward_reward:g}"
    if gamma != EnvTask.gamma:
        changed += f", discount {gamma:g}"
    return pushbox(
        config,
        name=name,
        env_id=V1_ENV_ID,
        description=f"MuJoCo push-box v1 (Section V, closer to the paper){changed}: "
        "Move To -> Push",
        env_kwargs=None if config == V1 else {"config": config},
        backward_reward=backward_reward,
        gamma=gamma,
    )


# Settings of the task rather than of the scene: the backward crossing's reward
# (EnvTask.backward_reward) and the discount per decision (EnvTask.gamma, which every
# learner trains with).
_TASK_SETTINGS = ("backward_reward", "gamma")


def pushbox_v1_trial(variant: str) -> EnvTask:
    """The `pushbox-v1-trial` family: PushBox-v1 with settings changed, e.g.
    `pushbox-v1-trial:yaw_damping=0.5,goal_width=3`, so that a calibration trial runs from main
    and its task name records what it changed (results/calibration/pushbox-v1.md).
    `backward_reward=R` and `gamma=G` are settings of the task, not of the scene."""
    pairs = variant.split(",")
    task_pairs = [p for p in pairs if p.partition("=")[0].strip() in _TASK_SETTINGS]
    rest = ",".join(p for p in pairs if p not in task_pairs)
    settings: dict[str, float] = {}
    for pair in task_pairs:
        name, _, text = pair.partition("=")
        settings[name.strip()] = float(setting_value(name.strip(), text, 0.0))
    gamma = settings.get("gamma", EnvTask.gamma)
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma={gamma:g}: the discount must lie in (0, 1)")
    config = v1_trial_config(rest) if rest else V1
    return pushbox_v1(
        config,
        name=f"pushbox-v1-trial:{variant}",
        backward_reward=settings.get("backward_reward"),
        gamma=gamma,
    )


pushbox_v1_trial.variants = (*V1_SETTINGS, *_TASK_SETTINGS)
pushbox_v1_trial.variant_help = (
    "PushBox-v1 with settings changed for a calibration trial, variant name=value[,name=value] "
    f"over: {', '.join(pushbox_v1_trial.variants)}"
)


def _push_manual(config: PushBoxConfig) -> EnvGivenController:
    return EnvGivenController(
        action="push",
        act=lambda obs: push_manual(obs, config),
        description="straight to the point behind the box, then straight at it",
    )


def _given(config: PushBoxConfig) -> dict[str, EnvGivenController]:
    """Push (Manual), and a noisy scripted Move To for checks of the hand-over."""
    noisy = EnvGivenController(
        action="move to",
        act=lambda obs: noisy_move_to(obs, config),
        description="straight at the box at a gain set by the layout, plus noise",
    )
    return {"push-manual": _push_manual(config), "noisy-move-to": noisy}


def pushbox_gates(config: GatesConfig = GATES) -> EnvTask:
    def boundary_distance(region: int, obs: np.ndarray) -> np.ndarray:
        if region == 0:
            return exit_distance(obs[:, 0:2] * config.half_size, config)
        return box_distance(obs, config)

    return EnvTask(
        name="pushbox-gates",
        description="push-box from a pen with two exits: Leave Pen -> Move To -> Push",
        env_id=GATES_ENV_ID,
        make_batch=lambda n: GatesBatch(n, config),
        bt=gates_bt(config),
        region_order=("leave pen", "move to", "push"),
        region_rewards=_rewards(config, "leave pen", "move to"),
        probe_observations=lambda: probe_observations(config),
        probe_layouts=PROBE_LAYOUTS,
        given_controllers={"push-manual": _push_manual(config)},
        boundary_distance=boundary_distance,
    )


__all__ = [
    "ENV_ID",
    "V1_ENV_ID",
    "GATES_ENV_ID",
    "PushBoxEnv",
    "gates_bt",
    "near_box",
    "probe_observations",
    "push_bt",
    "pushbox",
    "pushbox_gates",
    "pushbox_v1",
    "pushbox_v1_trial",
]
