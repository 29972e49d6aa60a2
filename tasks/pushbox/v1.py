"""`btbench/PushBox-v1`: the paper's push-box scene (Section V) as closely as MuJoCo allows
(issue 22); `btbench/PushBox-v0` and its references stay as they are.

What changes from v0, each for a reason the audit of v0 found:
- the agent never starts inside the Push region (on v0 about 38% of episodes did, so Move To
  and its hand-over, what vf-chaining is about, were skipped there): agent and box centres
  start at least `start_gap` > `push_distance` apart;
- the box slides and rotates (a hinge about z with rotational damping, second-order with
  friction like its slides), so a push off its centre turns it;
- the goal is a rectangle (1.5 m along the edge, 0.6 m deep) at a random place on a randomly
  chosen edge, not the whole edge;
- a 4 m plane, a 0.6 m box (the Push region, 2.5 box sides, is 1.5 m) and the agent's top
  speed 2.5 m/s, so that an approach and a push take about as long as the paper's episodes
  (about 200 of ML-Agents' 50 Hz steps for a success: the scripted pair takes 228 +- 74) and
  Push (RL) learns on two calibration seeds of three by 3M env steps (the only scene tried
  where it learned on more than one); the agent decides at 10 Hz (ML-Agents'
  default decision period of 5 steps), so a success is about 40-60 decisions. The straight
  Move To arrives at 1.74 m/s (median, 70% of top speed): on the 5 m plane, where it arrives
  at 2.15 m/s, neither learner learned by 3M env steps, and an agent that reaches top speed
  sooner (10 N, 4 N s/m) made Push (RL) fail (results/calibration/pushbox-v1.md, sections
  9-16);
- the 8-dim observation (the box's orientation is not observed, as in the paper) and Table I's
  rewards, failure when the agent or the box leaves the plane: as v0, except that Table I's
  -0.001 per time step is charged per paper step (5 per decision: `step_cost`).
The numbers come from the calibration on calibration seeds with pi_A and pi_E only
(results/calibration/pushbox-v1.md; the scene was adopted at its section 16).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from btbench.tasks.pushbox.env import (
    PushBoxConfig,
    PushBoxEnv,
    distance_to_goal,
    goal_rectangles,
)


@dataclass(frozen=True)
class PushBoxV1Config(PushBoxConfig):
    half_size: float = 2.0  # a 4 m plane
    box_side: float = 0.6  # the Push region is 1.5 m: room for Push (RL) to go round the box
    agent_damping: float = 2.0  # top speed force_scale / damping = 2.5 m/s
    box_rotates: bool = True
    yaw_damping: float = 0.05  # N m s/rad
    # 10 Hz decisions on 100 Hz physics: ML-Agents' default decision period of 5 academy steps
    # at Unity's 50 Hz (calibration decision 4, results/calibration/pushbox-v1.md).
    frame_skip: int = 10
    time_limit: int = 150  # decisions (15 s, 750 of the paper's 50 Hz steps)
    goal_width: float = 1.5  # m along its edge
    box_margin: float = 1.0  # m from every edge
    start_gap: float = 1.6  # m between agent and box centres: outside the Push region (1.5 m)
    max_speed: float = 3.0

    @property
    def paper_steps_per_step(self) -> float:
        """The paper's steps (ML-Agents academy steps at Unity's 50 Hz) in one decision: 5, so
        the step cost is -0.005 per decision, the paper's per second (calibration decision 8)."""
        return self.frame_skip * self.timestep / 0.02

    def layouts(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """A goal rectangle on a random edge at a random offset; the box anywhere clear of it;
        the agent anywhere at least `start_gap` from the box (never in the Push region)."""
        edge = rng.integers(0, 4, size=n)
        reach = self.half_size - self.goal_width / 2
        goal = goal_rectangles(edge, rng.uniform(-reach, reach, size=n), self)
        box = np.empty((n, 2))
        agent = np.empty((n, 2))
        box_edge = self.half_size - self.box_margin
        agent_edge = self.half_size - self.agent_margin
        for i in range(n):
            while True:
                box[i] = rng.uniform(-box_edge, box_edge, 2)
                if distance_to_goal(box[i : i + 1], goal[i : i + 1])[0] > 0.1:
                    break
            while True:
                agent[i] = rng.uniform(-agent_edge, agent_edge, 2)
                if np.linalg.norm(agent[i] - box[i]) >= self.start_gap:
                    break
        return {"goal": goal, "box": box, "agent": agent}


V1 = PushBoxV1Config()
V1_SETTINGS = tuple(f.name for f in fields(PushBoxV1Config))


def v1_trial_config(variant: str) -> PushBoxV1Config:
    """V1 with the settings of `variant` (`name=value` pairs joined by commas) changed; a
    ValueError names an unknown setting, a bad value or a start inside the Push region."""
    changes: dict[str, object] = {}
    for pair in variant.split(","):
        name, sep, text = pair.partition("=")
        name = name.strip()
        if not sep or name not in V1_SETTINGS:
            known = ", ".join(V1_SETTINGS)
            raise ValueError(f"{pair!r} is not name=value with a PushBox-v1 setting ({known})")
        changes[name] = setting_value(name, text, getattr(V1, name))
    config = replace(V1, **changes)
    if config.start_gap < config.push_distance:
        raise ValueError(
            f"start_gap {config.start_gap} is below the Push region's radius "
            f"{config.push_distance:g} (2.5 x box_side): agents would start inside it"
        )
    return config


def setting_value(name: str, text: str, default: object) -> object:
    """`text` as a value of the type of `default` (bool: true / false; a float must be
    finite); a ValueError names the setting."""
    try:
        if isinstance(default, bool):
            if text.strip().lower() not in ("true", "false"):
                raise ValueError(text)
            value: object = text.strip().lower() == "true"
        else:
            value = type(default)(text)
    except ValueError:
        raise ValueError(f"{name}={text!r}: not a {type(default).__name__}") from None
    if isinstance(value, float) and not np.isfinite(value):
        raise ValueError(f"{name}={text!r}: not finite")
    return value


def v1_changes(config: PushBoxV1Config) -> str:
    """The settings in which `config` differs from V1, as `name=value` pairs."""
    return ",".join(
        f"{name}={getattr(config, name)}"
        for name in V1_SETTINGS
        if getattr(config, name) != getattr(V1, name)
    )


class PushBoxV1Env(PushBoxEnv):
    def __init__(self, config: PushBoxV1Config = V1, render_mode: str | None = None) -> None:
        super().__init__(config, render_mode)
