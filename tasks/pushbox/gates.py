"""Push-box with a pen: `btbench/PushBoxGates-v0`, three regions Leave Pen -> Move To -> Push.

The agent starts in a walled pen at the left of a 4 m plane. The pen has two exits, gaps at the
right ends of its top and bottom walls, symmetric about the plane's middle. The box starts to
the right of the pen near that middle line; the goal strip lies along the top or the bottom
edge. Pushing the box to the top edge means pushing from below it, so the bottom exit is the
better one (and the top exit for the bottom edge): the agent that leaves by the other exit must
go around the box. Which exit is nearer the agent depends only on where it starts in the pen,
and the two exits are equally near the box, so the better exit is told by the Push region's
values alone, two boundaries after Leave Pen: a local Leave Pen takes the nearer exit, a
cooperative one sees only Move To's critic (equal for both exits), a value-chained one sees
Push's values through Move To's (docs: results/calibration/pushbox-gates.md has a picture).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from btbench.tasks.pushbox.batch import PushBoxBatch
from btbench.tasks.pushbox.env import PushBoxConfig, PushBoxEnv, goal_rectangles, mjcf

TOP, BOTTOM, NONE = 1, -1, 0  # which exit an episode left the pen by


@dataclass(frozen=True)
class GatesConfig(PushBoxConfig):
    half_size: float = 2.0  # a 4 m plane: the pen at the left, the box right of it
    time_limit: int = 400  # control steps (20 s): the paths are longer than in push-box
    agent_damping: float = 2.0  # top speed 2.5 m/s: the scene was calibrated and run with it
    goal_width: float = 4.0  # m: the strip runs along the whole top or bottom edge
    pen_left: float = -1.9  # m, x of the pen's left wall (0.1 m inside the plane's edge)
    pen_width: float = 1.2  # m, inner width of the pen along x
    pen_half_height: float = 1.0  # m, the pen spans y in [-1, 1]
    exit_width: float = 0.6  # m, each exit: the right end of the top / bottom wall
    wall_thickness: float = 0.05  # m (half thickness of the wall boxes)
    box_x: tuple[float, float] = (0.2, 0.8)  # m, range of the box's start
    box_y: float = 0.25  # m, the box starts with |y| below this

    @property
    def pen_right(self) -> float:
        return self.pen_left + self.pen_width

    def exits(self) -> np.ndarray:
        """(2, 2) centres of the top and bottom exits."""
        x = self.pen_right - self.exit_width / 2
        return np.array([[x, self.pen_half_height], [x, -self.pen_half_height]])

    def xml(self) -> str:
        left, right, h, t = self.pen_left, self.pen_right, self.pen_half_height, self.wall_thickness
        wall_end = right - self.exit_width
        z = 0.2
        walls = [
            (left, 0.0, t, h + t),
            (right, 0.0, t, h + t),
            ((left + wall_end) / 2, h, (wall_end - left) / 2, t),
            ((left + wall_end) / 2, -h, (wall_end - left) / 2, t),
        ]
        geoms = "".join(
            f'\n    <geom name="wall{k}" type="box" pos="{x} {y} {z}" size="{sx} {sy} {z}"'
            ' rgba="0.35 0.35 0.35 1"/>'
            for k, (x, y, sx, sy) in enumerate(walls)
        )
        return mjcf(self, walls=geoms).replace('model="pushbox"', 'model="pushbox-gates"')

    def layouts(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """Goal along the top or bottom edge, box right of the pen, agent anywhere in the pen."""
        edge = rng.integers(2, 4, size=n)  # 2: +y (top), 3: -y (bottom); see goal_rectangles
        goal = goal_rectangles(edge, np.zeros(n), self)
        box = np.column_stack(
            [rng.uniform(*self.box_x, n), rng.uniform(-self.box_y, self.box_y, n)]
        )
        inset = self.agent_radius + self.wall_thickness + 0.02
        agent = np.column_stack(
            [
                rng.uniform(self.pen_left + inset, self.pen_right - inset, n),
                rng.uniform(-self.pen_half_height + inset, self.pen_half_height - inset, n),
            ]
        )
        return {"goal": goal, "box": box, "agent": agent}


GATES = GatesConfig()


def in_pen(agent: np.ndarray, config: GatesConfig = GATES) -> np.ndarray:
    """The agent's centre inside the pen's walls (the Leave Pen region)."""
    return (
        (agent[:, 0] > config.pen_left)
        & (agent[:, 0] < config.pen_right)
        & (np.abs(agent[:, 1]) < config.pen_half_height)
    )


def better_exit(goal: np.ndarray) -> np.ndarray:
    """TOP or BOTTOM: the exit on the side of the box opposite the goal edge."""
    goal_top = (goal[:, 1] + goal[:, 3]) > 0
    return np.where(goal_top, BOTTOM, TOP)


def exit_distance(agent: np.ndarray, config: GatesConfig = GATES) -> np.ndarray:
    """Distance to the nearer exit's centre (Leave Pen's boundary band for cooperative-critic)."""
    return np.linalg.norm(agent[:, None, :] - config.exits()[None], axis=2).min(axis=1)


class PushBoxGatesEnv(PushBoxEnv):
    def __init__(self, config: GatesConfig = GATES, render_mode: str | None = None) -> None:
        super().__init__(config, render_mode)


class GatesBatch(PushBoxBatch):
    """The batched core, also recording by which exit each episode left the pen."""

    def __init__(self, n: int, config: GatesConfig = GATES) -> None:
        super().__init__(n, config)
        self.exit = np.zeros(n, dtype=np.int64)

    def reset(self, slots: np.ndarray, seeds: list[int | None] | None = None) -> np.ndarray:
        self.exit[np.asarray(slots, dtype=np.int64)] = NONE
        return super().reset(slots, seeds)

    def step(self, actions: np.ndarray):
        out = super().step(actions)
        agent = self.qpos[:, 0:2]
        left = (self.exit == NONE) & ~in_pen(agent, self.config)
        self.exit[left] = np.where(agent[left, 1] > 0, TOP, BOTTOM)
        return out

    def episode_extras(self, slot: int) -> dict[str, object]:
        """Per-episode columns for episodes.parquet: the exit taken and whether it was better."""
        taken = int(self.exit[slot])
        name = {TOP: "top", BOTTOM: "bottom", NONE: "none"}[taken]
        better = int(better_exit(self.goal[slot : slot + 1])[0])
        return {"exit": name, "better_exit": taken == better}
