"""Multi-room PointMaze tasks (gymnasium-robotics' PointMaze on maps of numbered rooms): the
`pointmaze` family, tasks `pointmaze:<layout>` (btbench.tasks.pointmaze.env: LAYOUTS).

The BT has one action per room: "go to room k + 1" while the ball is in room k, then the
target's action ("go to T", "go to A" or "go to B"; the mix reads which target was drawn), as
the gridrooms tasks. Regions are rooms (a door cell belongs to the room it opens into), so a
hand-over is entering the next room. Region rewards follow push-box's Table I pattern: the step
cost plus progress toward the room's nearest exit door (the last room: the target), +1 on
success; a forward crossing adds the local completion reward (local) or gamma * v_next(s')
(vf-chained), a backward one the failure reward. The progress is potential-based shaping,
gamma Phi_k(s') - Phi_k(s) with Phi_k = -0.1 per metre from room k's exit and 0 once the ball
has left room k (env.exit_progress): a plain 0.1 per metre closer (revision 0) made a room's
value at its entry grow with the entry's distance to its exit, so every look-ahead preferred
the door farther from what comes next (results/calibration/pointmaze.md, section 9). Now a
room's value is that of the unshaped reward less Phi_k, and the boundary values add Phi_k
back (EnvTask.region_potential). The global reward is the step cost plus 1 on success; the
single policy trains on the step cost, the success reward and the shaping of the whole task's
potential (Phi of the room the ball is in).

Importing this module registers `btbench/PointMazeRooms-v0` (kwarg `layout_name`).
"""

from __future__ import annotations

from functools import cache

import gymnasium as gym
import numpy as np

from btbench.bt import BT, Action, Condition, Fallback, Sequence
from btbench.task import EnvTask
from btbench.tasks.pointmaze.env import (
    GAMMA,
    LAYOUTS,
    STEP_COST,
    SUCCESS_RADIUS,
    PointMazeBatch,
    PointMazeConfig,
    exit_distance,
    exit_potential,
    goal_position,
    layout,
    observe,
    position,
)

ENV_ID = "btbench/PointMazeRooms-v0"
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="btbench.tasks.pointmaze.env:PointMazeRoomsEnv")

PROBE_LAYOUTS = 10  # probe states: every free cell's centre, jittered, in this many groups
PROBE_SEED = 4_000_000
EVAL_SLOTS = 100
REWARD_REVISION = 1  # 1: potential-based progress (0: 0.1 per metre closer, until 2026-12-24)


def _in_room(config: PointMazeConfig, k: int) -> Condition:
    maze = config.maze
    return Condition(f"in room >= {k}", lambda obs: maze.room_at(position(obs, maze)) >= k)


def _at_target(config: PointMazeConfig) -> Condition:
    maze = config.maze

    def near(obs: np.ndarray) -> np.ndarray:
        distance = np.linalg.norm(position(obs, maze) - goal_position(obs, maze), axis=1)
        return (obs[:, 6] > 0.5) & (distance <= SUCCESS_RADIUS)

    return Condition("at target", near)


def maze_bt(config: PointMazeConfig) -> BT:
    """Sequence(Fallback(in room >= 2, go to room 2), ..., the target's action)."""
    rooms = [
        Fallback(_in_room(config, k + 1), Action(f"go to room {k + 1}"))
        for k in range(1, config.maze.n_rooms)
    ]
    if config.target == "mix":
        a = config.targets()["A"]
        maze = config.maze
        is_a = Condition(
            "target is A",
            lambda obs: np.linalg.norm(goal_position(obs, maze) - a, axis=1) < 0.5,
        )
        last = Fallback(_at_target(config), Sequence(is_a, Action("go to A")), Action("go to B"))
    else:
        last = Fallback(_at_target(config), Action(f"go to {config.target}"))
    return BT(Sequence(*rooms, last))


def _region_rewards(config: PointMazeConfig, regions: tuple[str, ...]) -> dict:
    """Room k's action: the step cost plus `progress k`; the target's actions: the last
    room's progress."""
    n = config.maze.n_rooms

    def reward(k: int):
        return lambda info: STEP_COST + info[f"progress {k}"]

    return {name: reward(min(i + 1, n)) for i, name in enumerate(regions)}


def _single_reward(info: dict[str, np.ndarray]) -> np.ndarray:
    return STEP_COST + info["progress here"] + 1.0 * info["is_success"]


@cache
def probe_observations(config: PointMazeConfig) -> np.ndarray:
    """(PROBE_LAYOUTS * cells * targets, 7): the ball at rest near every free cell's centre
    (jittered, a group per draw), with each target the task can have (unknown in room 1 of
    the mix)."""
    maze = config.maze
    rng = np.random.default_rng(PROBE_SEED)
    cells = np.argwhere(maze.room > 0)
    rooms = maze.room[tuple(cells.T)]
    out = []
    for _ in range(PROBE_LAYOUTS):
        xy = maze.xy(cells) + rng.uniform(-0.25, 0.25, size=(len(cells), 2))
        for goal in config.targets().values():
            known = np.ones(len(cells), dtype=bool)
            if config.target == "mix":
                known = rooms == maze.n_rooms
            goals = np.broadcast_to(goal, xy.shape)
            out.append(observe(xy, np.zeros_like(xy), goals, known, maze))
    return np.concatenate(out)


def pointmaze(layout_name: str) -> EnvTask:
    """Task `pointmaze:<layout>` (LAYOUTS)."""
    config = layout(layout_name)
    bt = maze_bt(config)
    regions = bt.actions
    n = config.maze.n_rooms

    def boundary_distance(region: int, obs: np.ndarray) -> np.ndarray:
        return exit_distance(obs, config.maze)[min(region + 1, n)]

    def potential(region: int, obs: np.ndarray) -> np.ndarray:
        return exit_potential(obs, config.maze)[min(region + 1, n)]

    return EnvTask(
        name=f"pointmaze:{layout_name}",
        description=f"PointMaze, {layout_name}: {' -> '.join(regions)}",
        env_id=ENV_ID,
        make_batch=lambda k: PointMazeBatch(k, config),
        bt=bt,
        region_order=regions,
        region_rewards=_region_rewards(config, regions),
        probe_observations=lambda: probe_observations(config),
        probe_layouts=PROBE_LAYOUTS,
        training_reward=_single_reward,
        boundary_distance=boundary_distance,
        region_potential=potential,
        revision=REWARD_REVISION,
        gamma=GAMMA,
        eval_slots=EVAL_SLOTS,
        env_kwargs={"layout_name": layout_name},
    )


pointmaze.variants = tuple(LAYOUTS)
