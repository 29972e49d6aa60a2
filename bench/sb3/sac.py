"""The SAC learner of the sb3 backend (`algorithm = "sac"` in a configuration).

As with PPO, SB3's own `learn()` never runs: the shared stream hands each region's transitions
to `train`, which writes them into the region's replay buffer and runs SB3's `SAC.train` for
`utd` gradient steps per new transition. A region's episode ends where its restriction ends
(`done` on a forward or backward crossing and on the task's success or failure), so SAC
bootstraps only time-outs and steps that stay in the region.

`value(s)`, the estimate methods read (vf-chained's v_next), is SAC's soft state value

    V(s) = E_{a ~ pi(.|s)} [ min_i Q_i(s, a) - alpha * log pi(a | s) ],

estimated with `value_samples` actions per state. It is the quantity SAC's own target puts at
s' (r + gamma * V(s')), so a forward crossing valued by the next region's V continues the next
region's soft return exactly as one SAC over both regions would; it is the expected return of
the soft reward r_t - alpha * log pi(a_t | s_t) (tests/test_sac.py checks it against Monte
Carlo returns of a fixed policy).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import configure

from btbench.sb3.learners import Replay, _SpacesEnv

SAC_DEFAULTS: dict[str, Any] = {
    "learning_rate": 3e-4,
    "buffer_size": 300_000,
    "batch_size": 256,
    "tau": 0.005,
    "gamma": 0.99,
    # Auto-tuned from 0.01, not SB3's 1.0: the entropy bonus is paid per step and forfeited when
    # a region's episode ends, so with alpha near 1 it outweighs the +1 of completion (about
    # 2 alpha / (1 - gamma) of bonus left) and SAC learns to stay in every region: no agent left
    # the pen of pushbox-gates in 50k steps at "auto", 98% did at "auto_0.01" (calibration log).
    "ent_coef": "auto_0.01",
    # PPO's default MLP size: SB3's SAC default (256, 256) ran 39 gradient steps/s on one core
    # here against 106 for (64, 64) (batch 256), and SAC's cost is its gradient steps.
    "policy_kwargs": {"net_arch": [64, 64]},
}
_CHUNK_ROWS = 4096
# Ours, not SAC's constructor arguments.
LEARNER_DEFAULTS: dict[str, Any] = {
    "utd": 0.25,  # gradient steps per new transition of the region
    "learning_starts": 2_000,  # region transitions (uniform random actions) before training
    "value_samples": 8,  # actions per state in the soft-value estimate
}


class SACController:
    """A learned region on SAC: acts by its actor, learns from its own transitions only."""

    given = False
    on_policy = False

    def __init__(
        self, observation_space: gym.Space, action_space: gym.Space, sac: dict[str, Any], seed: int
    ) -> None:
        params = SAC_DEFAULTS | sac
        ours = {k: params.pop(k, v) for k, v in LEARNER_DEFAULTS.items()}
        self.utd = float(ours["utd"])
        self.learning_starts = int(ours["learning_starts"])
        self.value_samples = int(ours["value_samples"])
        self.gamma = params["gamma"]
        self.model = SAC(
            "MlpPolicy",
            _SpacesEnv(observation_space, action_space),
            learning_starts=0,
            seed=seed,
            device="cpu",
            verbose=0,
            **params,
        )
        self.model.set_logger(configure(None, [""]))
        self._low, self._high = action_space.low, action_space.high
        self._rng = np.random.default_rng(seed)
        self._credit = 0.0
        self.updates = 0

    @property
    def policy(self):
        return self.model.policy

    @property
    def buffer(self) -> ReplayBuffer:
        return self.model.replay_buffer

    @property
    def warming_up(self) -> bool:
        return self.buffer.size() < self.learning_starts

    def alpha(self) -> th.Tensor:
        model = self.model
        if model.log_ent_coef is not None:
            return th.exp(model.log_ent_coef.detach())
        return model.ent_coef_tensor

    def act(
        self, obs: np.ndarray, deterministic: bool = False, envs: np.ndarray | None = None
    ) -> tuple[np.ndarray, ...]:
        """(env actions, actions in [-1, 1] as stored, None, None) for a batch."""
        if self.warming_up and not deterministic:
            scaled = self._rng.uniform(-1.0, 1.0, (len(obs), *self._low.shape)).astype(np.float32)
        else:
            with th.no_grad():
                tensor = th.as_tensor(obs, dtype=th.float32)
                scaled = self.policy.actor(tensor, deterministic=deterministic).numpy()
        actions = self.policy.unscale_action(scaled)
        return np.clip(actions, self._low, self._high), scaled, None, None

    def value(self, obs: np.ndarray) -> np.ndarray:
        """The soft state value (module docstring), `value_samples` actions per state."""
        k = self.value_samples
        out = np.empty(len(obs))
        rows = max(_CHUNK_ROWS // k, 1)  # states per forward pass: cache-sized tensors
        with th.no_grad():
            for start in range(0, len(obs), rows):
                part = th.as_tensor(obs[start : start + rows], dtype=th.float32)
                tensor = part.repeat_interleave(k, dim=0)
                actions, log_prob = self.policy.actor.action_log_prob(tensor)
                q = th.min(th.cat(self.policy.critic(tensor, actions), dim=1), dim=1)[0]
                soft = (q - self.alpha() * log_prob).reshape(len(part), k).mean(dim=1)
                out[start : start + len(part)] = soft.numpy()
        return out

    def train(self, replay: Replay, progress_remaining: float) -> None:
        _extend(self.buffer, replay)
        if self.warming_up:
            return
        self._credit += self.utd * len(replay)
        steps = int(self._credit)
        self._credit -= steps
        if steps:
            self.model._current_progress_remaining = progress_remaining
            self.model.train(gradient_steps=steps, batch_size=self.model.batch_size)
            self.updates += 1

    def save(self, path: str) -> None:
        self.model.save(path, exclude=["replay_buffer"])


def _extend(buffer: ReplayBuffer, replay: Replay) -> None:
    """Write a batch of transitions into a one-env replay buffer (ring order, as `add` would)."""
    n = len(replay)
    if n > buffer.buffer_size:
        raise ValueError(f"{n} transitions do not fit a replay buffer of {buffer.buffer_size}")
    slots = (buffer.pos + np.arange(n)) % buffer.buffer_size
    buffer.observations[slots, 0] = replay.obs
    buffer.next_observations[slots, 0] = replay.next_obs
    buffer.actions[slots, 0] = replay.actions
    buffer.rewards[slots, 0] = replay.rewards
    buffer.dones[slots, 0] = replay.dones
    buffer.timeouts[slots, 0] = 0.0
    if buffer.pos + n >= buffer.buffer_size:
        buffer.full = True
    buffer.pos = int((buffer.pos + n) % buffer.buffer_size)
