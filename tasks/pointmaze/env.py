"""Multi-room PointMaze episodes: gymnasium-robotics' PointMaze (a force-actuated ball on a
MuJoCo plane, 1 m cells, 100 Hz, speed clipped at 5 m/s) on a map of numbered rooms.

A map is text: `#` wall, a digit the room of a free cell (a door cell carries the number of the
room it opens into, so stepping into a door is entering that room), `A` / `B` / `T` target
cells (in the last room). An episode starts at a uniformly drawn cell of room 1 and ends on
success (the ball within `SUCCESS_RADIUS` of the target, PointMaze's own rule) or at the time
limit; there is no failure. The target is either fixed (`target` "A", "B" or "T"), or drawn
the moment the ball first enters the target room: A with probability `p_a`, else B (the
continuous Figure 1's mix; until then the observation's target is unknown).

The agent acts every `action_repeat` physics steps. Observation (7, float32): the ball's x, y
over the map's half extent, its velocity over 5 m/s, the target's x, y over the half extent
(zeros while unknown) and 1 if the target is known. `env.py` holds the maps' geometry as
arrays, so the BT, rewards and distances are numpy functions of observations.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.utils import seeding

from btbench.env_batch import EnvListBatch
from btbench.tasks.gridrooms import FIG1_MAP

# gymnasium-robotics prints a notice about its Adroit envs to stderr on import: not ours to show.
with contextlib.redirect_stderr(io.StringIO()):
    from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

SUCCESS_RADIUS = 0.45  # m: PointMaze's success distance
TOP_SPEED = 5.0  # m/s: PointEnv clips the velocity here
POSITION_NOISE = 0.25  # cells: PointMaze's uniform noise on start and target positions
OBS_DIM = 7
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
STEP_COST = -0.001  # Table I's per-step reward (as push-box)
PROGRESS_PER_METRE = 0.1  # a region's shaping potential per metre from its exit
GAMMA = 0.99  # the tasks' discount (EnvTask.gamma), which the shaping's F = GAMMA Phi' - Phi uses


@dataclass(frozen=True)
class MazeMap:
    """A map's geometry: rooms per cell, door cells between rooms and target cells."""

    text: str
    rows: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        rows = tuple(line for line in self.text.strip().splitlines())
        if len({len(r) for r in rows}) != 1:
            raise ValueError("a maze map's rows must have equal lengths")
        object.__setattr__(self, "rows", rows)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.rows), len(self.rows[0])

    @cached_property
    def half_extent(self) -> np.ndarray:
        """(x, y) half sizes of the map in metres (observations are scaled by them)."""
        height, width = self.shape
        return np.array([width / 2.0, height / 2.0])

    @cached_property
    def room(self) -> np.ndarray:
        """(rows, cols) room number of each cell; 0 for walls; target cells take the room they
        lie in (the last room)."""
        out = np.zeros(self.shape, dtype=np.int64)
        last = max(int(c) for row in self.rows for c in row if c.isdigit())
        for i, row in enumerate(self.rows):
            for j, c in enumerate(row):
                out[i, j] = int(c) if c.isdigit() else last if c in "ABT" else 0
        return out

    @property
    def n_rooms(self) -> int:
        return int(self.room.max())

    def cells(self, char: str) -> np.ndarray:
        """(k, 2) row, column of the cells marked `char`."""
        return np.argwhere(np.array([list(r) for r in self.rows]) == char)

    def xy(self, cells: np.ndarray) -> np.ndarray:
        """Centres (x, y) in metres of cells (row, col), as PointMaze places them."""
        cells = np.atleast_2d(cells)
        height, width = self.shape
        return np.stack([cells[:, 1] + 0.5 - width / 2.0, height / 2.0 - cells[:, 0] - 0.5], 1)

    def room_at(self, xy: np.ndarray) -> np.ndarray:
        """(N,) room number under positions (N, 2); walls (never reached by the ball's centre)
        read as 0."""
        height, width = self.shape  # np.clip's checks cost more than the rest: a clamp by hand
        col = np.minimum(
            np.maximum(np.floor(xy[:, 0] + width / 2.0).astype(np.int64), 0), width - 1
        )
        row = np.minimum(
            np.maximum(np.floor(height / 2.0 - xy[:, 1]).astype(np.int64), 0), height - 1
        )
        return self.room[row, col]

    @cached_property
    def exits(self) -> dict[int, np.ndarray]:
        """Room k -> (m, 2) centres of the door cells out of it (cells of room k + 1 next to
        a cell of room k)."""
        out: dict[int, list] = {}
        room = self.room
        for i, j in np.argwhere(room > 1):
            k = room[i, j] - 1
            neighbours = [room[i + di, j + dj] for di, dj in ((0, 1), (0, -1), (1, 0), (-1, 0))]
            if k in neighbours and (room[i, j] != self.n_rooms or self.rows[i][j].isdigit()):
                out.setdefault(int(k), []).append((i, j))
        return {k: self.xy(np.array(v)) for k, v in out.items()}

    def path_length(self, sources: np.ndarray, targets: np.ndarray) -> int:
        """The longest, over `sources` cells, shortest 4-neighbour path in cells (metres) to
        the nearest of `targets` cells."""
        free = self.room > 0
        distance = np.full(self.shape, -1, dtype=np.int64)
        frontier = [tuple(c) for c in np.atleast_2d(targets)]
        for cell in frontier:
            distance[cell] = 0
        while frontier:
            ahead = []
            for i, j in frontier:
                for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                    if free[a, b] and distance[a, b] < 0:
                        distance[a, b] = distance[i, j] + 1
                        ahead.append((a, b))
            frontier = ahead
        reach = distance[tuple(np.atleast_2d(sources).T)]
        if (reach < 0).any():
            raise ValueError("a start cell cannot reach the target")
        return int(reach.max())

    def maze_map(self) -> list[list[int]]:
        """PointMaze's map: 1 wall, 0 free."""
        return [[1 if c == "#" else 0 for c in row] for row in self.rows]


@dataclass(frozen=True)
class PointMazeConfig:
    """A multi-room PointMaze task (module docstring)."""

    map_text: str
    target: str = "T"  # "A", "B", "T": fixed; "mix": A with p_a, else B, drawn on entry
    p_a: float = 0.3
    action_repeat: int = 5  # physics steps (0.01 s) per decision: 20 Hz

    @cached_property
    def maze(self) -> MazeMap:
        return MazeMap(self.map_text)

    @cached_property
    def time_limit(self) -> int:
        """Decisions per episode: twice the longest start-to-target path at top speed (set by
        this rule before any result, never tuned)."""
        names = "AB" if self.target == "mix" else self.target
        targets = np.concatenate([self.maze.cells(n) for n in names])
        metres = max(self.maze.path_length(self.maze.cells("1"), t[None]) for t in targets)
        per_metre = 1.0 / (TOP_SPEED * 0.01 * self.action_repeat)
        return int(np.ceil(2.0 * metres * per_metre))

    def targets(self) -> dict[str, np.ndarray]:
        """Target name -> its cell's centre (x, y)."""
        names = "AB" if self.target == "mix" else self.target
        return {name: self.maze.xy(self.maze.cells(name))[0] for name in names}


# In the spirit of Erskine et al.'s multi-room maze (their layout is not published in what we
# could read: results/calibration/ccp-papers.md): three rooms in a row; room 1 opens into room 2
# by an upper and a lower door, room 2 into room 3 by one door at the bottom, so which door of
# room 1 is better depends on room 2 (one boundary: what a cooperative critic can see); the
# target T lies in room 3.
ROOMS_MAP = """
#################
#1111#2222#33333#
#111122222#33333#
#1111#2222#33333#
#1111#2222#33333#
#1111#2222#333T3#
#1111#2222#33333#
#1111#2222#33333#
#1111#2222#33333#
#111122222333333#
#################
"""

# Layouts of the `pointmaze` family: the Erskine-style rooms and the continuous Figure 1 (the
# gridrooms map, 1 m cells: two doors from room 1 into room 2, target A by the upper door,
# B by the lower one, or the 30/70 mix drawn on entering room 2).
LAYOUTS = {
    "rooms": PointMazeConfig(ROOMS_MAP, "T"),
    "fig1-a": PointMazeConfig(FIG1_MAP, "A"),
    "fig1-b": PointMazeConfig(FIG1_MAP, "B"),
    "fig1-mix": PointMazeConfig(FIG1_MAP, "mix"),
}


def layout(name: str | PointMazeConfig) -> PointMazeConfig:
    if isinstance(name, PointMazeConfig):
        return name
    if name not in LAYOUTS:
        raise ValueError(f"unknown pointmaze layout {name!r}; one of {sorted(LAYOUTS)}")
    return LAYOUTS[name]


def observe(qpos: np.ndarray, qvel: np.ndarray, goal: np.ndarray, known: np.ndarray, maze):
    """(N, 7) observations (module docstring) of balls at qpos (N, 2) with velocities qvel."""
    scale = maze.half_extent
    shown = np.where(known[:, None], goal / scale, 0.0)
    parts = [qpos / scale, qvel / TOP_SPEED, shown, known[:, None].astype(np.float64)]
    return np.concatenate(parts, axis=1).astype(np.float32)


def position(obs: np.ndarray, maze: MazeMap) -> np.ndarray:
    """(N, 2) ball positions in metres from observations."""
    return obs[:, :2].astype(np.float64) * maze.half_extent


def goal_position(obs: np.ndarray, maze: MazeMap) -> np.ndarray:
    return obs[:, 4:6].astype(np.float64) * maze.half_extent


class PointMazeRoomsEnv(gym.Env):
    """`btbench/PointMazeRooms-v0`: one episode of a multi-room PointMaze (module docstring).
    info: `is_success`, `failure` (always False), `room` (the room reached) and `target`
    (0 unknown, 1 A, 2 B, 3 T)."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self, layout_name: str | PointMazeConfig = "rooms", render_mode: str | None = None
    ) -> None:
        self.config = config = layout(layout_name)
        self.maze = config.maze
        self.raw = PointMazeEnv(
            maze_map=self.maze.maze_map(),
            render_mode=render_mode,
            continuing_task=True,  # never ends or moves its own target: this class decides
            reset_target=False,
        )
        # gymnasium-robotics writes the maze's XML into the temp folder and never removes it
        # (one file per env built); the model is loaded, so the file is not read again.
        Path(self.raw.tmp_xml_file_path).unlink(missing_ok=True)
        self.render_mode = render_mode
        if render_mode is not None:  # the whole map from above
            self.raw.point_env.mujoco_renderer.default_cam_config = {
                "distance": 2.8 * float(self.maze.half_extent.max()),
                "elevation": -90.0,
                "azimuth": 90.0,
                "lookat": np.zeros(3),
            }
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._targets = config.targets()
        self._starts = self.maze.cells("1")
        self.steps = 0
        self.goal = np.zeros(2)
        self.target = 0
        self._rng, _ = seeding.np_random(None)

    def _noisy(self, xy: np.ndarray) -> np.ndarray:
        return xy + self._rng.uniform(-POSITION_NOISE, POSITION_NOISE, size=2)

    def _set_target(self, name: str) -> None:
        self.goal = self._noisy(self._targets[name])
        self.target = " ABT".index(name)
        self.raw.goal = self.goal.copy()
        self.raw.update_target_site_pos()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng, _ = seeding.np_random(seed)
        cell = self._starts[self._rng.integers(len(self._starts))]
        start = self._noisy(self.maze.xy(cell)[0])
        self.goal, self.target = np.zeros(2), 0
        if self.config.target != "mix":
            self._set_target(self.config.target)
        raw = self.raw.point_env
        raw.init_qpos[:2] = start
        raw.reset(seed=int(self._rng.integers(2**31)))
        raw.set_state(np.concatenate([start, raw.init_qpos[2:]]), np.zeros_like(raw.init_qvel))
        self.steps = 0
        return self._obs(), self._info(False)

    def _obs(self) -> np.ndarray:
        data, known = self.raw.point_env.data, np.array([self.target > 0])
        qpos, qvel = data.qpos[None, :2], data.qvel[None, :2]
        return observe(qpos, qvel, self.goal[None], known, self.maze)[0]

    def _info(self, success: bool) -> dict:
        room = int(self.maze.room_at(self.raw.point_env.data.qpos[None, :2])[0])
        return {"is_success": success, "failure": False, "room": room, "target": self.target}

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        point = self.raw.point_env
        for _ in range(self.config.action_repeat):
            physics_step(point.model, point.data, action)
        self.steps += 1
        xy = self.raw.point_env.data.qpos[:2]
        in_last = self.maze.room_at(xy[None])[0] == self.maze.n_rooms
        if self.target == 0 and in_last:  # the mix: drawn on entering the target room
            self._set_target("A" if self._rng.random() < self.config.p_a else "B")
        success = bool(self.target > 0 and np.linalg.norm(xy - self.goal) <= SUCCESS_RADIUS)
        truncated = not success and self.steps >= self.config.time_limit
        reward = STEP_COST + float(success)
        return self._obs(), reward, success, truncated, self._info(success)

    def render(self):
        return self.raw.point_env.render()

    def close(self) -> None:
        self.raw.close()


def physics_step(model: mujoco.MjModel, data: mujoco.MjData, action: np.ndarray) -> None:
    """One step of gymnasium-robotics' `PointEnv.step` on an action already in [-1, 1], the same
    MuJoCo calls in the same order (so the same bits: tests/test_pointmaze.py) without its
    Python around them (PointEnv.step took a third of a smoke run, this takes about half of
    that): the velocity clipped at TOP_SPEED and the state made current, the control set, one
    physics step, the post-constraint forces."""
    qvel = data.qvel  # clipped by two ufuncs: np.clip's bits for a fraction of its time
    np.minimum(np.maximum(qvel, -TOP_SPEED, out=qvel), TOP_SPEED, out=qvel)
    mujoco.mj_forward(model, data)
    data.ctrl[:] = action
    mujoco.mj_step(model, data)
    mujoco.mj_rnePostConstraint(model, data)


def _twin(env: PointMazeRoomsEnv) -> PointMazeRoomsEnv:
    """Another env on the same compiled MuJoCo model, with MuJoCo data, start arrays and a random
    stream of its own (compiling a maze takes about 0.15 s; a copy, even `copy.deepcopy`, goes
    through gymnasium's EzPickle, which compiles it again)."""
    point = object.__new__(type(env.raw.point_env))
    point.__dict__ = dict(env.raw.point_env.__dict__)
    point.data = mujoco.MjData(point.model)
    point.init_qpos, point.init_qvel = point.init_qpos.copy(), point.init_qvel.copy()
    point.mujoco_renderer = None  # a twin is never rendered
    raw = object.__new__(type(env.raw))
    raw.__dict__ = dict(env.raw.__dict__, point_env=point)
    twin = object.__new__(PointMazeRoomsEnv)
    twin.__dict__ = dict(env.__dict__, raw=raw, goal=env.goal.copy())
    twin._rng, _ = seeding.np_random(None)
    return twin


class PointMazeBatch(EnvListBatch):
    """`n` PointMaze episodes, one env per slot, stepped in turn (btbench.env_batch). Slot i
    reset with seed k plays exactly the episode of `PointMazeRoomsEnv.reset(seed=k)`."""

    def __init__(self, n: int, config: PointMazeConfig) -> None:
        self.config = config
        first = PointMazeRoomsEnv(config)
        super().__init__([first] + [_twin(first) for _ in range(n - 1)])

    # A training snapshot (btbench.sb3.snapshot) pickles the batch: each slot's MuJoCo state
    # (mjSTATE_INTEGRATION: what makes the next steps bitwise, the solver's warm start
    # included), target, step count and random stream; the envs are built again around them.
    resumable = True
    _SLOT = ("goal", "target", "steps", "_rng")

    def __getstate__(self) -> dict:
        slots = []
        for env in self.envs:
            point = env.raw.point_env
            physics = np.empty(mujoco.mj_stateSize(point.model, _STATE))
            mujoco.mj_getState(point.model, point.data, physics, _STATE)
            slots.append({"physics": physics} | {k: getattr(env, k) for k in self._SLOT})
        kept = {"n": self.n, "config": self.config, "_obs": self._obs, "_ended": self._ended}
        return kept | {"slots": slots}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["n"], state["config"])
        for env, slot in zip(self.envs, state["slots"], strict=True):
            point = env.raw.point_env
            mujoco.mj_setState(point.model, point.data, slot.pop("physics"), _STATE)
            mujoco.mj_forward(point.model, point.data)
            for k, v in slot.items():
                setattr(env, k, v)
            if env.target:
                env.raw.goal = env.goal.copy()
        self._obs, self._ended = state["_obs"], state["_ended"]

    def step(self, actions: np.ndarray):
        """info: `is_success`, `failure` and the region rewards' progress terms (`progress`:
        exit_progress)."""
        before = self.observe()
        reward, terminated, truncated, _ = self.step_each(actions)
        info = {"is_success": terminated.copy(), "failure": np.zeros(self.n, dtype=bool)}
        info |= exit_progress(before, self.observe(), self.envs[0].maze, terminated)
        return self.observe(), reward, terminated, truncated, info


def exit_distance(obs: np.ndarray, maze: MazeMap) -> dict[int, np.ndarray]:
    """Room k -> (N,) distance in metres from each ball to room k's nearest exit (a door into
    room k + 1); for the last room, to the target (0 while it is unknown)."""
    xy = position(obs, maze)
    out = {
        k: np.linalg.norm(xy[:, None, :] - doors[None], axis=2).min(axis=1)
        for k, doors in maze.exits.items()
    }
    known = obs[:, 6] > 0.5
    out[maze.n_rooms] = np.where(known, np.linalg.norm(xy - goal_position(obs, maze), axis=1), 0.0)
    return out


def exit_potential(obs: np.ndarray, maze: MazeMap) -> dict[int, np.ndarray]:
    """Room k -> (N,) the shaping potential Phi_k = -PROGRESS_PER_METRE x (distance to room k's
    exit, exit_distance): 0 at the exit, lower the farther the ball is from it."""
    return {k: -PROGRESS_PER_METRE * d for k, d in exit_distance(obs, maze).items()}


def exit_progress(
    before: np.ndarray, after: np.ndarray, maze: MazeMap, ended: np.ndarray
) -> dict[str, np.ndarray]:
    """The step's progress terms, potential-based shaping F = GAMMA Phi(s') - Phi(s) (Ng, Harada
    and Russell 1999), with Phi(s') = 0 where the episode it shapes has ended:

    - `progress k` for every room k, on room k's potential (exit_potential), 0 at s' once the
      ball has left room k or the task `ended` (success): over an episode of room k's region
      its discounted sum is -Phi_k(s_0) whatever the path, so the region's value is that of its
      reward without the progress, minus Phi_k (a boundary value adds Phi_k back: EnvTask's
      `region_potential`);
    - `progress here`, on the whole task's potential Phi(s) = Phi_room(s)(s) (the single policy's
      shaping), 0 at s' once the task ended: entering a room far from its exit costs what the
      room then pays back.
    """
    start, end = exit_potential(before, maze), exit_potential(after, maze)
    room_before = maze.room_at(position(before, maze))
    room_after = maze.room_at(position(after, maze))
    progress = {
        k: GAMMA * np.where((room_after == k) & ~ended, end[k], 0.0) - start[k] for k in start
    }
    phi_before, phi_after = np.zeros(len(before)), np.zeros(len(after))
    for k in start:
        phi_before[room_before == k] = start[k][room_before == k]
        phi_after[room_after == k] = end[k][room_after == k]
    here = GAMMA * np.where(ended, 0.0, phi_after) - phi_before
    return {f"progress {k}": v for k, v in progress.items()} | {"progress here": here}
