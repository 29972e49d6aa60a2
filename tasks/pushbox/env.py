"""The push-box scene of the paper's Section V in MuJoCo: `btbench/PushBox-v0`.

A ball agent pushes a box into a goal strip on a randomly chosen edge of a square mission area.
Both bodies move on two slide joints each (the box does not rotate, the observation has no
orientation), with viscous damping and Coulomb friction on the joints as the friction of the
floor, so the dynamics are second order with friction. The agent is driven by a horizontal
force. All sizes and physics constants live in `PushBoxConfig`; `CONFIG` is the calibrated one.

Physics, observation and reward are numpy functions of the physics state, shared by the
gymnasium env (one state) and the batched evaluator (many states): same state, same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np

STEP_COST = -0.001  # Table I: every time step
SUCCESS_REWARD = 1.0
FAILURE_REWARD = -1.0


@dataclass(frozen=True)
class PushBoxConfig:
    half_size: float = 1.5  # the mission area is [-half_size, half_size]^2 (m)
    box_side: float = 0.4  # m; the Push region is ||p_agent - p_box|| < 2.5 * box_side
    box_mass: float = 1.0  # kg
    agent_radius: float = 0.15  # m
    agent_mass: float = 1.0  # kg
    force_scale: float = 5.0  # N at action 1
    # N s/m: top speed force_scale / agent_damping = 1.25 m/s. At 2.5 m/s (damping 2) the local
    # Move To delivered the agent into the Push region so fast that Push (RL) learned to brake
    # and then stand still on about half the seeds (results/calibration/pushbox.md).
    agent_damping: float = 4.0
    box_damping: float = 3.0  # N s/m, viscous friction of the box on the floor
    box_friction: float = 0.0  # N, Coulomb friction: a dead zone that stalled PPO (see notes)
    timestep: float = 0.01  # s, physics step
    frame_skip: int = 5  # physics steps per control step (20 Hz control)
    time_limit: int = 300  # control steps (15 s)
    goal_depth: float = 0.6  # m, depth of the goal strip along its edge
    goal_width: float = 3.0  # m, length of the goal strip along its edge (the whole edge)
    box_margin: float = 1.0  # m, box starts this far from every edge: d_start >= 0.4 m (notes)
    agent_margin: float = 0.2  # m, agent starts at least this far from every edge
    start_gap: float = 0.5  # m, minimum start distance between agent and box centres
    max_speed: float = 3.0  # m/s, velocity observation scale
    box_rotates: bool = False  # v1: a hinge about z lets the box turn when pushed off-centre
    yaw_damping: float = 0.0  # N m s/rad, rotational friction of the box on the floor

    @property
    def push_distance(self) -> float:
        return 2.5 * self.box_side

    @property
    def paper_steps_per_step(self) -> float:
        """The paper's steps in one control step (v0 counts its steps as the paper's)."""
        return 1.0

    @property
    def step_cost(self) -> float:
        """Table I's -0.001 for every one of the paper's time steps, per control step."""
        return STEP_COST * self.paper_steps_per_step

    def xml(self) -> str:
        """The MJCF scene of this configuration."""
        return mjcf(self)

    def layouts(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """Random starts of this configuration (the batch and the env both draw through it)."""
        return sample_layouts(rng, n, self)


CONFIG = PushBoxConfig()


def mjcf(config: PushBoxConfig, walls: str = "") -> str:
    c = config
    h = c.box_side / 2
    yaw = (
        f'\n      <joint name="box_yaw" type="hinge" axis="0 0 1" damping="{c.yaw_damping}"/>'
        if c.box_rotates
        else ""
    )
    return f"""
<mujoco model="pushbox">
  <option timestep="{c.timestep}" gravity="0 0 0" integrator="implicitfast">
    <flag warmstart="disable"/>
  </option>
  <visual><global offwidth="640" offheight="640"/></visual>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="{c.half_size} {c.half_size} 0.05"
          rgba="0.85 0.85 0.85 1" contype="0" conaffinity="0"/>
    <geom name="goal" type="box" size="1 1 0.002" pos="0 0 0.002" rgba="0.2 0.4 1 0.6"
          contype="0" conaffinity="0"/>{walls}
    <body name="agent" pos="0 0 {c.agent_radius}">
      <joint name="agent_x" type="slide" axis="1 0 0" damping="{c.agent_damping}"/>
      <joint name="agent_y" type="slide" axis="0 1 0" damping="{c.agent_damping}"/>
      <geom name="agent" type="sphere" size="{c.agent_radius}" mass="{c.agent_mass}"
            rgba="0.1 0.2 0.9 1"/>
    </body>
    <body name="box" pos="0 0 {h}">
      <joint name="box_x" type="slide" axis="1 0 0" damping="{c.box_damping}"
             frictionloss="{c.box_friction}"/>
      <joint name="box_y" type="slide" axis="0 1 0" damping="{c.box_damping}"
             frictionloss="{c.box_friction}"/>{yaw}
      <geom name="box" type="box" size="{h} {h} {h}" mass="{c.box_mass}" rgba="0.9 0.1 0.1 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="agent_x" gear="{c.force_scale}" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="agent_y" gear="{c.force_scale}" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


# qpos / qvel layout of the model: agent x, agent y, box x, box y (then, on v1, the box's yaw).
AGENT, BOX, POSITIONS = slice(0, 2), slice(2, 4), slice(0, 4)


def goal_rectangles(edge: np.ndarray, offset: np.ndarray, config: PushBoxConfig) -> np.ndarray:
    """(N, 4) goal strips [x_min, y_min, x_max, y_max]: edge 0..3 = +x, -x, +y, -y."""
    h, d, w = config.half_size, config.goal_depth, config.goal_width / 2
    near = np.where(edge % 2 == 0, h - d, -h)  # the strip's extent in depth ...
    far = np.where(edge % 2 == 0, h, -h + d)
    depth_in_x = edge < 2  # ... is along x for the +x / -x edges
    return np.stack(
        [
            np.where(depth_in_x, near, offset - w),
            np.where(depth_in_x, offset - w, near),
            np.where(depth_in_x, far, offset + w),
            np.where(depth_in_x, offset + w, far),
        ],
        axis=1,
    )


def distance_to_goal(box: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Euclidean distance from box centres (N, 2) to goal rectangles (N, 4); 0 inside."""
    dx = np.maximum(np.maximum(goal[:, 0] - box[:, 0], box[:, 0] - goal[:, 2]), 0.0)
    dy = np.maximum(np.maximum(goal[:, 1] - box[:, 1], box[:, 1] - goal[:, 3]), 0.0)
    return np.hypot(dx, dy)


def goal_centres(goal: np.ndarray) -> np.ndarray:
    return np.column_stack([(goal[:, 0] + goal[:, 2]) / 2, (goal[:, 1] + goal[:, 3]) / 2])


def observe(
    qpos: np.ndarray, qvel: np.ndarray, goal: np.ndarray, config: PushBoxConfig
) -> np.ndarray:
    """(N, 8) observation, each entry in [-1, 1]: agent position, agent velocity, goal centre
    relative to the agent, box relative to the agent (paper Section V-B)."""
    agent, box = qpos[:, AGENT], qpos[:, BOX]
    span = 2 * config.half_size
    obs = np.concatenate(
        [
            agent / config.half_size,
            qvel[:, AGENT] / config.max_speed,
            (goal_centres(goal) - agent) / span,
            (box - agent) / span,
        ],
        axis=1,
    )
    return np.clip(obs, -1.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class StepOutcome:
    reward: np.ndarray  # global reward of the task (the single behaviour's, Table I)
    progress: np.ndarray  # Delta_dist: normalised reduction of the box's distance to the goal
    success: np.ndarray
    failure: np.ndarray


def outcome(
    qpos: np.ndarray,
    prev_distance: np.ndarray,
    start_distance: np.ndarray,
    goal: np.ndarray,
    config: PushBoxConfig,
) -> tuple[StepOutcome, np.ndarray]:
    """Rewards and termination of a control step; also the new box-to-goal distance."""
    distance = distance_to_goal(qpos[:, BOX], goal)
    progress = (prev_distance - distance) / start_distance
    outside = np.abs(qpos[:, POSITIONS]).max(axis=1) > config.half_size
    success = (distance == 0.0) & ~outside
    failure = outside
    reward = config.step_cost + progress + SUCCESS_REWARD * success + FAILURE_REWARD * failure
    return StepOutcome(reward, progress, success, failure), distance


def sample_layouts(
    rng: np.random.Generator, n: int, config: PushBoxConfig
) -> dict[str, np.ndarray]:
    """Random goal strips, box and agent starts (box outside the goal, agent clear of the box)."""
    c = config
    edge = rng.integers(0, 4, size=n)
    offset = rng.uniform(-(c.half_size - c.goal_width / 2), c.half_size - c.goal_width / 2, size=n)
    goal = goal_rectangles(edge, offset, c)
    box = np.empty((n, 2))
    agent = np.empty((n, 2))
    for i in range(n):
        while True:
            box[i] = rng.uniform(-(c.half_size - c.box_margin), c.half_size - c.box_margin, 2)
            if distance_to_goal(box[i : i + 1], goal[i : i + 1])[0] > 0.1:
                break
        while True:
            agent[i] = rng.uniform(-(c.half_size - c.agent_margin), c.half_size - c.agent_margin, 2)
            if np.linalg.norm(agent[i] - box[i]) >= c.start_gap:
                break
    return {"goal": goal, "box": box, "agent": agent}


class PushBoxEnv(gym.Env):
    """Full task MDP P0 with the task's global reward. Exposes `model`, `data`, `frame_skip`."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, config: PushBoxConfig = CONFIG, render_mode: str | None = None) -> None:
        self.config = config
        self.model = mujoco.MjModel.from_xml_string(config.xml())
        self.data = mujoco.MjData(self.model)
        self.frame_skip = config.frame_skip
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(8,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._goal_geom = self.model.geom("goal").id
        self._renderer: mujoco.Renderer | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        layout = self.config.layouts(self.np_random, 1)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[AGENT] = layout["agent"][0]
        self.data.qpos[BOX] = layout["box"][0]
        self.goal = layout["goal"]
        g = self.goal[0]
        self.model.geom_pos[self._goal_geom, :2] = goal_centres(self.goal)[0]
        self.model.geom_size[self._goal_geom, :2] = [(g[2] - g[0]) / 2, (g[3] - g[1]) / 2]
        mujoco.mj_forward(self.model, self.data)
        self.distance = distance_to_goal(self.data.qpos[None, BOX], self.goal)
        self.start_distance = self.distance.copy()
        self.steps = 0
        return self._obs(), self._info()

    def step(self, action):
        self.data.ctrl[:] = np.clip(action, -1.0, 1.0)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        result, self.distance = outcome(
            self.data.qpos[None], self.distance, self.start_distance, self.goal, self.config
        )
        self.steps += 1
        terminated = bool(result.success[0] or result.failure[0])
        truncated = not terminated and self.steps >= self.config.time_limit
        info = self._info() | {
            "progress": float(result.progress[0]),
            "is_success": bool(result.success[0]),
            "failure": bool(result.failure[0]),
        }
        return self._obs(), float(result.reward[0]), terminated, truncated, info

    def _obs(self) -> np.ndarray:
        return observe(self.data.qpos[None], self.data.qvel[None], self.goal, self.config)[0]

    def _info(self) -> dict:
        return {"goal": self.goal[0].copy()}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, 480, 480)
        camera = mujoco.MjvCamera()
        camera.lookat[:] = 0.0
        camera.distance = 3.2 * self.config.half_size
        camera.elevation = -90.0
        self._renderer.update_scene(self.data, camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
