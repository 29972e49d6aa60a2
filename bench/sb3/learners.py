"""Controllers of the sb3 backend: a PPO learner per learned region, a given controller with a
critic trained by the PPO value loss alone (the paper's Push (Manual)), and one `value(obs)`.

Learners do not run SB3's own `learn()`: the shared stream (stream.py) collects each region's
transitions, and `train(batch)` hands them to PPO's update through a filled RolloutBuffer.

Seeds of one configuration train together (seed batching): `SeedGroup` holds one controller
per seed (member) of a region and hands each its own rows. PPO keeps SB3's own update, one
member after the other: its minibatches are large (1024 rows), so its cost is arithmetic that
stacking would not save, and SB3's update (gradient clipping by the global norm, its shuffles)
stays the reference. Each controller keeps a private copy of the global random state (torch's
and numpy's: SB3 samples actions and shuffles minibatches from them), swapped in around each
call, so a member draws exactly what it would draw trained alone.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from copy import deepcopy
from dataclasses import dataclass, fields, replace
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F  # noqa: N812

from btbench.task import EnvGivenController

PPO_DEFAULTS: dict[str, Any] = {
    "learning_rate": 3e-4,
    "n_epochs": 5,
    "batch_size": 1024,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
}


@dataclass
class Batch:
    """One region's transitions from a chunk of the shared stream, with GAE targets."""

    obs: np.ndarray
    actions: np.ndarray  # as sampled (before clipping to the action space)
    values: np.ndarray
    log_probs: np.ndarray
    advantages: np.ndarray
    returns: np.ndarray
    members: np.ndarray  # the seed (member of the group) of each row

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def targets(self) -> np.ndarray:
        return self.returns


@dataclass
class Replay:
    """One region's transitions from a chunk of the shared stream, for an off-policy learner;
    `dones` marks the ends of the region's restriction episodes (not time-outs)."""

    obs: np.ndarray
    actions: np.ndarray  # scaled to [-1, 1]
    rewards: np.ndarray
    next_obs: np.ndarray
    dones: np.ndarray
    members: np.ndarray  # the seed (member of the group) of each row
    # Forward crossings (1.0) and the boundary reward each row's reward includes (what a
    # cooperative-critic's extended critic takes out, btbench.sb3.cooperative); None: zeros.
    forward: np.ndarray | None = None
    bonus: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("forward", "bonus"):
            if getattr(self, name) is None:
                setattr(self, name, np.zeros(len(self.obs), dtype=np.float32))

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def targets(self) -> np.ndarray:
        return self.rewards


def rows_of(batch: Batch | Replay, rows: np.ndarray) -> Batch | Replay:
    """The batch's rows `rows`, in their order."""
    return replace(batch, **{f.name: getattr(batch, f.name)[rows] for f in fields(batch)})


class PrivateRandom:
    """A private copy of the global random state (torch, numpy) for `with` blocks."""

    def __init__(self) -> None:
        self.state = (th.get_rng_state(), np.random.get_state())  # noqa: NPY002

    @contextmanager
    def active(self) -> Iterator[None]:
        outside = (th.get_rng_state(), np.random.get_state())  # noqa: NPY002
        th.set_rng_state(self.state[0])
        np.random.set_state(self.state[1])  # noqa: NPY002
        try:
            yield
        finally:
            self.state = (th.get_rng_state(), np.random.get_state())  # noqa: NPY002
            th.set_rng_state(outside[0])
            np.random.set_state(outside[1])  # noqa: NPY002


class SeedGroup:
    """One region's controllers for the members of a seed group, side by side (module
    docstring); the interface the stream and the training loop use, as SACController's."""

    def __init__(self, build: Callable[[int], PPOController], seeds: list[int]) -> None:
        self.controllers, self.random = [], []
        for seed in seeds:  # SB3 seeds the global state: each keeps its own as it was built
            self.controllers.append(build(seed))
            self.random.append(PrivateRandom())
        controllers = self.controllers
        self.k = len(controllers)
        self.given = controllers[0].given
        self.on_policy = controllers[0].on_policy
        self.gamma, self.gae_lambda = controllers[0].gamma, controllers[0].gae_lambda
        self.alive = np.ones(self.k, dtype=bool)

    def _each(self, members: np.ndarray) -> Iterator[tuple[int, np.ndarray, PPOController]]:
        for m in np.flatnonzero(self.alive):
            rows = np.flatnonzero(members == m)
            if rows.size:
                with self.random[m].active():
                    yield m, rows, self.controllers[m]

    def act(
        self,
        obs: np.ndarray,
        members: np.ndarray,
        envs: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, ...]:
        shape = self.controllers[0].model.action_space.shape
        actions = np.zeros((len(obs), *shape), dtype=np.float32)
        raw, values = actions.copy(), np.zeros(len(obs))
        log_probs = np.zeros(len(obs), dtype=np.float32)
        for _, rows, controller in self._each(members):
            local = None if envs is None else envs[rows]
            out = controller.act(obs[rows], deterministic=deterministic, envs=local)
            actions[rows], raw[rows], values[rows], log_probs[rows] = out
        return actions, raw, values, log_probs

    def value(self, obs: np.ndarray, members: np.ndarray) -> np.ndarray:
        out = np.zeros(len(obs))
        for _, rows, controller in self._each(members):
            out[rows] = controller.value(obs[rows])
        return out

    def values_all(self, obs: np.ndarray) -> np.ndarray:
        """(K, N): every member's value of the same N states."""
        return np.stack([c.value(obs) for c in self.controllers])

    def train(self, batch: Batch, progress_remaining: float) -> None:
        for _, rows, controller in self._each(batch.members):
            controller.train(rows_of(batch, rows), progress_remaining)

    def train_value(self, batch: Batch) -> None:
        for _, rows, controller in self._each(batch.members):
            controller.train_value(rows_of(batch, rows))

    def remember(self, obs: np.ndarray, returns: np.ndarray, members: np.ndarray) -> None:
        """Hand each member its hand-over entries (GivenController.remember)."""
        for _, rows, controller in self._each(members):
            controller.remember(obs[rows], returns[rows])

    def finite(self) -> np.ndarray:
        """(K,) whether each member's parameters are all finite."""
        return np.array([_finite(c.policy.parameters()) for c in self.controllers])

    def member(self, m: int) -> PPOController:
        return self.controllers[m]


class _SpacesEnv(VecEnv):
    """The spaces SB3 needs to build a model; never stepped."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        super().__init__(1, observation_space, action_space)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [None]

    def _never(self, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError("the spaces env of a learner is never stepped")

    reset = step_async = step_wait = close = set_attr = env_method = env_is_wrapped = _never


class PPOController:
    """A learned region: acts by its PPO policy and learns from its own transitions only."""

    given = False
    on_policy = True

    def __init__(
        self, observation_space: gym.Space, action_space: gym.Space, ppo: dict[str, Any], seed: int
    ) -> None:
        params = deepcopy(PPO_DEFAULTS | ppo)  # SB3 may write into policy_kwargs
        self.gamma = params["gamma"]
        self.gae_lambda = params["gae_lambda"]
        self.model = PPO(
            "MlpPolicy",
            _SpacesEnv(observation_space, action_space),
            n_steps=params["batch_size"],
            seed=seed,
            device="cpu",
            verbose=0,
            **params,
        )
        # configure(None, ...) would leave an empty tempdir/SB3-<time> folder per learner.
        self.model.set_logger(Logger(folder=None, output_formats=[]))
        self._low, self._high = action_space.low, action_space.high
        self.updates = 0
        self._matrices: th.Tensor | None = None  # gSDE: one exploration matrix per stream env
        self._acts = 0

    @property
    def policy(self):
        return self.model.policy

    def act(
        self, obs: np.ndarray, deterministic: bool = False, envs: np.ndarray | None = None
    ) -> tuple[np.ndarray, ...]:
        """(env actions, raw actions, values, log probs) for a batch of observations; `envs`
        (the stream's env index of each row) keeps gSDE's exploration per env."""
        with th.no_grad():
            tensor = th.as_tensor(obs, dtype=th.float32)
            if self.model.use_sde and not deterministic and envs is not None:
                actions, values, log_probs = self._explore(tensor, envs)
            else:
                actions, values, log_probs = self.policy(tensor, deterministic=deterministic)
        raw = actions.numpy()
        return np.clip(raw, self._low, self._high), raw, values.numpy().ravel(), log_probs.numpy()

    def _explore(self, obs: th.Tensor, envs: np.ndarray) -> tuple[th.Tensor, ...]:
        """gSDE (Raffin et al. 2022): noise latent(s) @ M_env with one matrix M per stream env,
        drawn again every `sde_sample_freq` steps the controller acts (-1: after each update).
        The noise is a smooth function of the state, so a damped agent driven by it moves
        consistently instead of averaging per-step noise away."""
        policy = self.policy
        self._acts += 1
        freq = self.model.sde_sample_freq
        if (
            self._matrices is None
            or len(self._matrices) <= envs.max()
            or (freq > 0 and self._acts % freq == 0)
        ):
            std = policy.action_dist.get_std(policy.log_std)
            n = max(int(envs.max()) + 1, 0 if self._matrices is None else len(self._matrices))
            self._matrices = th.distributions.Normal(th.zeros_like(std), std).sample((n,))
        distribution = policy.get_distribution(obs)
        noise = th.einsum("bi,bij->bj", distribution._latent_sde, self._matrices[envs])
        actions = distribution.distribution.mean + noise
        return actions, policy.predict_values(obs), distribution.log_prob(actions)

    def value(self, obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return self.policy.predict_values(th.as_tensor(obs, dtype=th.float32)).numpy().ravel()

    def train(self, batch: Batch, progress_remaining: float) -> None:
        self.model.rollout_buffer = _filled_buffer(self.model, batch)
        self.model._current_progress_remaining = progress_remaining
        self.model.train()
        self.updates += 1
        self._matrices = None  # the exploration of the new policy

    def train_value(self, batch: Batch) -> None:
        """Policy evaluation: the PPO value loss alone on TD(lambda) targets (GAE returns). The
        value network is separate from the policy's (SB3's MlpPolicy), so the actions do not
        change: Adam steps only parameters that received a gradient."""
        self._fit_value(batch.obs, batch.returns)

    def _fit_value(self, obs: np.ndarray, targets: np.ndarray) -> None:
        model = self.model
        policy = model.policy
        policy.set_training_mode(True)
        returns = th.as_tensor(targets, dtype=th.float32)
        obs = th.as_tensor(obs, dtype=th.float32)
        generator = np.random.default_rng(self.updates)
        for _ in range(model.n_epochs):
            order = generator.permutation(len(returns))
            for start in range(0, len(order), model.batch_size):
                take = order[start : start + model.batch_size]
                values = policy.predict_values(obs[take]).flatten()
                loss = model.vf_coef * F.mse_loss(returns[take], values)
                policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(policy.parameters(), model.max_grad_norm)
                policy.optimizer.step()
        policy.set_training_mode(False)
        self.updates += 1

    def save(self, path: str) -> None:
        self.model.save(path)


ENTRY_MEMORY = 4096  # hand-over entries a given controller's value fit keeps (per seed)


class GivenController(PPOController):
    """A given controller: its own actions; a critic trained by the value loss only, i.e.
    policy evaluation (Lemma 2, Remark 1), where it is read: on TD(lambda) targets (GAE returns)
    of the stream's visits and on the Monte Carlo returns of the last `ENTRY_MEMORY` hand-over
    entries (stream.py), each update fitting both together. An entry is one state in a region
    episode of hundreds, so TD alone leaves the value at the hand-overs to generalisation
    (issue 22: on push-v3 it said -0.58..0.38 where the expert's return was 1.51)."""

    given = True
    entry_memory = ENTRY_MEMORY

    def __init__(self, controller: EnvGivenController, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.controller = controller
        self.entry_obs = np.zeros((0, *self.model.observation_space.shape), dtype=np.float32)
        self.entry_returns = np.zeros(0)

    def remember(self, obs: np.ndarray, returns: np.ndarray) -> None:
        """Keep hand-over entries with their Monte Carlo returns (the newest ENTRY_MEMORY)."""
        keep = max(len(self.entry_returns) + len(returns) - self.entry_memory, 0)
        self.entry_obs = np.concatenate([self.entry_obs, obs])[keep:]
        self.entry_returns = np.concatenate([self.entry_returns, returns])[keep:]

    def train_value(self, batch: Batch) -> None:
        obs = np.concatenate([batch.obs, self.entry_obs])
        self._fit_value(obs, np.concatenate([batch.returns, self.entry_returns]))

    def act(
        self, obs: np.ndarray, deterministic: bool = False, envs: np.ndarray | None = None
    ) -> tuple[np.ndarray, ...]:
        actions = np.asarray(self.controller.act(obs), dtype=np.float32)
        return actions, actions, self.value(obs), np.zeros(len(obs), dtype=np.float32)

    def train(self, batch: Batch, progress_remaining: float) -> None:
        self.train_value(batch)


def _finite(params: Iterator[th.Tensor]) -> bool:
    return all(bool(th.isfinite(p).all()) for p in params)


def _filled_buffer(model: PPO, batch: Batch) -> RolloutBuffer:
    buffer = RolloutBuffer(
        len(batch),
        model.observation_space,
        model.action_space,
        device="cpu",
        gamma=model.gamma,
        gae_lambda=model.gae_lambda,
        n_envs=1,
    )
    buffer.observations[:, 0] = batch.obs
    buffer.actions[:, 0] = batch.actions
    buffer.values[:, 0] = batch.values
    buffer.log_probs[:, 0] = batch.log_probs
    buffer.advantages[:, 0] = batch.advantages
    buffer.returns[:, 0] = batch.returns
    buffer.pos = len(batch)
    buffer.full = True
    return buffer
