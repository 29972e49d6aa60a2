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

The gradient steps are `SACUpdate`, not `SAC.train`: the same losses in the same order (entropy
coefficient, critic, actor on the updated critic, Polyak target), on SB3's networks and
optimizers, with less Python per step: minibatches indexed straight from the replay arrays with
the controller's own torch generator, the Gaussian log-density in its reparameterised form, Adam
fused, the target update one `_foreach_lerp_`, the critic's parameters out of the actor's
backward pass. SAC's cost here is its gradient steps (64 x 64 networks, so per-op overhead, not
arithmetic): about 1.8x faster per step than `SAC.train` (tests/benchmarks/test_bench_training.py
prints both); tests/test_sac.py checks one step against `SAC.train` on the same minibatch.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import configure
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN

from btbench.errors import SpecError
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
_LOG_SQRT_2PI = 0.5 * float(np.log(2.0 * np.pi))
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
        self.update = SACUpdate(self.model, seed)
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
            self.update(steps)
            self.updates += 1

    def save(self, path: str) -> None:
        self.model.save(path, exclude=["replay_buffer"])


class SACUpdate:
    """`SAC.train(gradient_steps)` for a constant learning rate (module docstring).

    The actor's objective reads `model.critic`, which cooperative-critic replaces by its blend
    (btbench.sb3.cooperative); the critic's loss reads the own critic, `model.policy.critic`.
    """

    def __init__(self, model: SAC, seed: int) -> None:
        _check_covered(model)
        self.model = model
        self.generator = th.Generator().manual_seed(seed)
        rate = model.lr_schedule(1)
        critic = model.policy.critic
        if model.policy.optimizer_class is th.optim.Adam:  # SB3's, fused (same arithmetic)
            kwargs = model.policy.optimizer_kwargs | {"lr": rate, "fused": True}
            model.actor.optimizer = th.optim.Adam(model.actor.parameters(), **kwargs)
            critic.optimizer = th.optim.Adam(critic.parameters(), **kwargs)
        if model.log_ent_coef is not None:
            model.ent_coef_optimizer = th.optim.Adam([model.log_ent_coef], lr=rate, fused=True)
        self._steps = 0
        self._critic_params = list(critic.parameters())
        self._actor_params = list(model.actor.parameters())
        self._target_params = list(model.critic_target.parameters())
        self._buffer = buffer = model.replay_buffer
        self._arrays = [
            th.from_numpy(a[:, 0])
            for a in (
                buffer.observations,
                buffer.actions,
                buffer.rewards,
                buffer.next_observations,
                buffer.dones,
            )
        ]

    def sample(self, batch_size: int) -> list[th.Tensor]:
        if self.model.replay_buffer is not self._buffer:
            raise RuntimeError("SACUpdate samples views of the buffer it was built on")
        index = th.randint(self.model.replay_buffer.size(), (batch_size,), generator=self.generator)
        return [a[index] for a in self._arrays]

    def policy_sample(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """A squashed-Gaussian action and its log-probability, as `actor.action_log_prob`."""
        actor = self.model.actor
        latent = actor.latent_pi(obs)
        mean = actor.mu(latent)
        log_std = actor.log_std(latent).clamp(LOG_STD_MIN, LOG_STD_MAX)
        noise = th.randn_like(mean)
        action = th.tanh(mean + log_std.exp() * noise)
        log_prob = (-0.5 * noise.square() - log_std - _LOG_SQRT_2PI).sum(dim=1)
        log_prob = log_prob - th.log(1.0 - action.square() + 1e-6).sum(dim=1)
        return action, log_prob

    def __call__(self, gradient_steps: int) -> None:
        model = self.model
        model.policy.set_training_mode(True)
        critic = model.policy.critic
        for _ in range(gradient_steps):
            obs, actions, rewards, next_obs, dones = self.sample(model.batch_size)
            actions_pi, log_prob = self.policy_sample(obs)
            if model.ent_coef_optimizer is not None:
                ent_coef = model.log_ent_coef.detach().exp()
                # the gradient of SAC's loss -(log_ent_coef * (log_prob + target)).mean()
                shortfall = log_prob.detach() + model.target_entropy
                model.log_ent_coef.grad = -shortfall.mean().reshape(1)
                _adam_step(model.ent_coef_optimizer)
            else:
                ent_coef = model.ent_coef_tensor
            with th.no_grad():
                next_actions, next_log_prob = self.policy_sample(next_obs)
                next_q = _min_q(model.critic_target(next_obs, next_actions))
                soft = next_q - ent_coef * next_log_prob
                target = (rewards + (1.0 - dones) * model.gamma * soft).unsqueeze(1)
            current = th.cat(critic(obs, actions), dim=1)
            critic_loss = 0.5 * (current - target).square().mean(dim=0).sum()
            _zero_grad(self._critic_params)
            critic_loss.backward()
            _adam_step(critic.optimizer)
            _requires_grad(self._critic_params, False)  # the actor's loss needs no critic grads
            try:
                actor_loss = (ent_coef * log_prob - _min_q(model.critic(obs, actions_pi))).mean()
                if actor_loss.requires_grad:  # False only where the actor is held fixed
                    _zero_grad(self._actor_params)
                    actor_loss.backward()
                    _adam_step(model.actor.optimizer)
            finally:
                _requires_grad(self._critic_params, True)
            self._steps += 1
            if self._steps % model.target_update_interval == 0:
                with th.no_grad():
                    th._foreach_lerp_(self._target_params, self._critic_params, model.tau)
        model._n_updates += gradient_steps


def _check_covered(model: SAC) -> None:
    """SpecError for a SAC setting whose update `SACUpdate` does not implement."""
    rates = {model.lr_schedule(left) for left in (1.0, 0.5, 0.0)}
    space = model.observation_space
    uncovered = {
        "use_sde (gSDE exploration)": model.use_sde,
        "a learning_rate schedule (it must be a constant)": len(rates) > 1,
        "target_update_interval other than 1": model.target_update_interval != 1,
        "n_steps other than 1 (n-step returns)": getattr(model, "n_steps", 1) != 1,
        "a replay_buffer_class": type(model.replay_buffer) is not ReplayBuffer,
        "optimize_memory_usage": model.replay_buffer.optimize_memory_usage,
        "share_features_extractor": model.policy.share_features_extractor,
        "batch normalisation": bool(model.batch_norm_stats),
        "observations other than a flat float32 box": not (
            isinstance(space, gym.spaces.Box)
            and len(space.shape) == 1
            and space.dtype == np.float32
        ),
    }
    for what, present in uncovered.items():
        if present:
            raise SpecError(f"sac: the learner does not support {what}")


def _adam_step(optimizer: th.optim.Adam) -> None:
    """`optimizer.step()` of a fused Adam with one parameter group, without its Python: the
    first step builds the state, later ones call the fused kernel on it directly."""
    cache = getattr(optimizer, "_btbench_fused", None)
    if cache and cache[-1] is not optimizer.param_groups[0]:  # a load_state_dict since
        cache = None
    if cache is None or cache is False:
        optimizer.step()
        if cache is False:
            return
        group = optimizer.param_groups[0]
        plain = len(optimizer.param_groups) == 1 and group["fused"] and not group["amsgrad"]
        special = group["maximize"] or group["differentiable"] or group["decoupled_weight_decay"]
        if not plain or special:
            optimizer._btbench_fused = False  # not the case the direct call covers
            return
        params = group["params"]
        states = [optimizer.state[p] for p in params]
        cache = optimizer._btbench_fused = (
            params,
            [state["exp_avg"] for state in states],
            [state["exp_avg_sq"] for state in states],
            [state["step"] for state in states],
            group,
        )
        return
    params, exp_avg, exp_avg_sq, steps, group = cache
    beta1, beta2 = group["betas"]
    th._foreach_add_(steps, 1)
    th._fused_adam_(
        params,
        [p.grad for p in params],
        exp_avg,
        exp_avg_sq,
        [],
        steps,
        lr=group["lr"],
        beta1=beta1,
        beta2=beta2,
        weight_decay=group["weight_decay"],
        eps=group["eps"],
        amsgrad=False,
        maximize=False,
    )


def _requires_grad(params: list[th.Tensor], flag: bool) -> None:
    for p in params:
        p.requires_grad_(flag)


def _zero_grad(params: list[th.Tensor]) -> None:
    for p in params:
        p.grad = None


def _min_q(q_values: tuple[th.Tensor, ...]) -> th.Tensor:
    return th.cat(q_values, dim=1).amin(dim=1)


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
