"""Push (Manual): the paper's hand-written push controller (Section V-B).

It moves straight to the point opposite the goal with respect to the box, then straight at the
box. Full force until it is there, so it arrives fast and overshoots: deliberately not robust to
fast arrivals, as in the paper. It reads everything from the observation.
"""

from __future__ import annotations

import zlib

import numpy as np

from btbench.tasks.pushbox.env import CONFIG, PushBoxConfig

BEHIND = 0.15  # m between the agent's surface and the box's back face at the approach point
ALIGNED = 0.12  # m: lateral offset within which the agent pushes instead of repositioning
GAIN = 4.0  # 1/m: P-gain towards the approach point, saturating at full force


def positions(obs: np.ndarray, config: PushBoxConfig = CONFIG) -> tuple[np.ndarray, ...]:
    """Agent, goal centre and box positions (m) from a batch of observations."""
    agent = obs[:, 0:2] * config.half_size
    span = 2 * config.half_size
    return agent, agent + obs[:, 4:6] * span, agent + obs[:, 6:8] * span


def push_manual(obs: np.ndarray, config: PushBoxConfig = CONFIG) -> np.ndarray:
    agent, goal, box = positions(obs, config)
    to_goal = goal - box
    u = to_goal / np.maximum(np.linalg.norm(to_goal, axis=1, keepdims=True), 1e-9)
    standoff = config.box_side / 2 + config.agent_radius + BEHIND
    approach = box - u * standoff
    rel = agent - box
    along = np.sum(rel * u, axis=1)  # negative behind the box
    lateral = np.abs(rel[:, 0] * u[:, 1] - rel[:, 1] * u[:, 0])
    behind = (along < -config.box_side / 2) & (lateral < ALIGNED)
    towards_box = box - agent
    towards_box /= np.maximum(np.linalg.norm(towards_box, axis=1, keepdims=True), 1e-9)
    action = np.where(behind[:, None], towards_box, GAIN * (approach - agent))
    scale = np.maximum(np.abs(action).max(axis=1, keepdims=True), 1.0)
    return (action / scale).astype(np.float32)


def noisy_move_to(obs: np.ndarray, config: PushBoxConfig = CONFIG) -> np.ndarray:
    """A scripted Move To for checks of the hand-over (not the paper's): straight at the box at
    a gain the layout sets (0.3-1.0 of full force) plus Gaussian noise (std 0.3) drawn from
    each observation's bytes, so the Push region is entered at a spread of speeds and angles
    and the same state gives the same action."""
    agent, _, box = positions(obs, config)
    gain = 0.3 + 0.7 * np.abs(np.sin(box[:, 0] * 7919.0))
    to_box = box - agent
    direction = to_box / np.maximum(np.linalg.norm(to_box, axis=1, keepdims=True), 1e-9)
    rows = np.ascontiguousarray(obs, dtype=np.float32)
    noise = np.stack(
        [np.random.default_rng(zlib.crc32(row.tobytes())).normal(0.0, 0.3, 2) for row in rows]
    )
    return np.clip(gain[:, None] * direction + noise, -1.0, 1.0).astype(np.float32)
