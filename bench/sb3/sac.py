"""The SAC learner of the sb3 backend (`algorithm = "sac"` in a configuration).

As with PPO, SB3's own `learn()` never runs: the shared stream hands each region's transitions
to `train`, which writes them into the region's replay buffer and runs `utd` gradient steps per
new transition. A region's episode ends where its restriction ends (`done` on a forward or
backward crossing and on the task's success or failure), so SAC bootstraps only time-outs and
steps that stay in the region.

`value(s)`, the estimate methods read (vf-chained's v_next), is SAC's soft state value

    V(s) = E_{a ~ pi(.|s)} [ min_i Q_i(s, a) - alpha * log pi(a | s) ],

estimated with `value_samples` actions per state. It is the quantity SAC's own target puts at
s' (r + gamma * V(s')), so a forward crossing valued by the next region's V continues the next
region's soft return exactly as one SAC over both regions would; it is the expected return of
the soft reward r_t - alpha * log pi(a_t | s_t) (tests/test_sac.py checks it against Monte
Carlo returns of a fixed policy).

One learner serves all the seeds of a seed group (btbench.sb3.train: train_group): SB3 builds
each seed's networks (so their initialisation is SB3's, from the seed), the learner stacks them
along a leading seed axis (btbench.sb3.stacked) and runs the gradient steps of every seed in
one pass: SB3's `SAC.train` losses in its order (entropy coefficient, critic, actor on the
updated critic, Polyak target), with Adam per seed. Small networks on a CPU cost per op, not
per multiply, so K seeds cost far less than K times one (tests/benchmarks/
test_bench_seed_batch.py prints the figures). tests/test_sac.py checks the steps against
`SAC.train` on the same minibatches; tests/test_seed_batch.py checks that a seed trained in a
group is the seed trained alone.
"""

from __future__ import annotations

from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN
from torch import nn

from btbench.errors import SpecError
from btbench.sb3.cooperative import Cooperation
from btbench.sb3.learners import Replay, _SpacesEnv
from btbench.sb3.stacked import Members, StackedAdam, StackedMLP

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
    """A learned region on SAC for a group of seeds (members) trained side by side: each member
    has its own networks (stacked, btbench.sb3.stacked), replay buffer, random streams
    (warm-up actions, minibatch indices, action noise, value samples) and step counts, so member
    k of a group is the experiment that seed alone would be, up to float rounding."""

    given = False
    on_policy = False

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.Space,
        sac: dict[str, Any],
        seeds: list[int],
    ) -> None:
        params = deepcopy(SAC_DEFAULTS | sac)  # SB3 writes into policy_kwargs
        ours = {k: params.pop(k, v) for k, v in LEARNER_DEFAULTS.items()}
        self.utd = float(ours["utd"])
        self.learning_starts = int(ours["learning_starts"])
        self.value_samples = int(ours["value_samples"])
        capacity = int(params.pop("buffer_size"))
        # SB3 builds each member's networks (its initialisation, from the member's seed) and
        # checks the settings; its replay buffer is never used.
        self.models = [
            SAC(
                "MlpPolicy",
                _SpacesEnv(observation_space, action_space),
                buffer_size=1,
                learning_starts=0,
                seed=seed,
                device="cpu",
                verbose=0,
                **params,
            )
            for seed in seeds
        ]
        model = self.models[0]
        _check_covered(model)
        self.k = k = len(seeds)
        self.seeds = list(seeds)
        self.gamma, self.tau, self.batch_size = model.gamma, model.tau, model.batch_size
        self.obs_dim = observation_space.shape[0]
        self.act_dim = action_space.shape[0]
        self.actor, self.critic = _actor(model, k), _critic(model, k)
        for m, member in enumerate(self.models):
            self.actor.load(m, 0, _actor_linears(member.actor))
            for c, q in enumerate(member.critic.q_networks):
                self.critic.load(m, c, _linears(q))
        self.target = self.critic.flat.detach().clone()  # SB3's target starts as the critic
        rate = float(model.lr_schedule(1))
        kwargs = _adam_kwargs(model)
        self.actor_optimizer = StackedAdam([self.actor.flat], rate, **kwargs)
        self.critic_optimizer = StackedAdam([self.critic.flat], rate, **kwargs)
        self.target_entropy = float(model.target_entropy) if model.log_ent_coef is not None else 0
        if model.log_ent_coef is not None:
            init = th.cat([m.log_ent_coef.detach() for m in self.models])
            self.log_alpha = init.clone().requires_grad_(True)
            self.alpha_optimizer = StackedAdam([self.log_alpha], rate)
        else:
            self.log_alpha = None
            self.fixed_alpha = th.tensor([float(m.ent_coef_tensor) for m in self.models])
        self._low, self._high = action_space.low, action_space.high
        self._scale = model.policy.unscale_action
        self._rngs = [np.random.default_rng(seed) for seed in seeds]  # warm-up actions
        self._index = [th.Generator().manual_seed(seed) for seed in seeds]
        self._noise = [th.Generator().manual_seed(seed + 2**48) for seed in seeds]
        self._value_noise = [th.Generator().manual_seed(seed + 2**49) for seed in seeds]
        # obs | action | reward | next obs | done | forward crossing | boundary reward
        width = 2 * self.obs_dim + self.act_dim + 4
        self._data = th.from_numpy(np.zeros((k, capacity, width), dtype=np.float32))
        self.capacity = capacity
        self._ring_starts = th.arange(k).unsqueeze(1) * capacity
        self.size = np.zeros(k, dtype=np.int64)
        self._pos = np.zeros(k, dtype=np.int64)
        self._credit = np.zeros(k)
        self.alive = np.ones(k, dtype=bool)
        self._cooperation: Cooperation | None = None

    # A training snapshot (btbench.sb3.snapshot) keeps the filled rows of the replay rings only.
    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_data"] = self._data[:, : int(self.size.max(initial=0))].clone()
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        filled = state.pop("_data")
        k, rows, width = filled.shape
        data = np.zeros((k, state["capacity"], width), dtype=np.float32)
        data[:, :rows] = filled.numpy()
        self.__dict__.update(state, _data=th.from_numpy(data))

    # -- acting and values

    def alpha(self) -> th.Tensor:
        """(K,) entropy coefficients."""
        if self.log_alpha is None:
            return self.fixed_alpha
        return self.log_alpha.detach().exp()

    @property
    def warming_up(self) -> np.ndarray:
        return self.size < self.learning_starts

    def act(
        self,
        obs: np.ndarray,
        members: np.ndarray,
        envs: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, ...]:
        """(env actions, actions in [-1, 1] as stored, None, None) for rows of the members."""
        group = Members(members, self.k)
        scaled = np.zeros((len(obs), self.act_dim), dtype=np.float32)
        random = self.warming_up & (not deterministic)
        learned = [m for m in range(self.k) if group.counts[m] and self.alive[m] and not random[m]]
        if learned:
            with th.no_grad():
                mean, log_std = self._head(group.pad(th.as_tensor(obs, dtype=th.float32)))
                if deterministic:
                    action = th.tanh(mean)
                else:
                    noise = th.zeros_like(mean)
                    for m in learned:
                        noise[m, : group.counts[m]] = self._draw(self._noise[m], group.counts[m])
                    action = th.tanh(mean + log_std.exp() * noise)
            out = group.unpad(action).numpy()
            rows = np.isin(group.member, learned)
            scaled[rows] = out[rows]
        for m in np.flatnonzero(random & self.alive & (group.counts > 0)):
            shape = (group.counts[m], self.act_dim)
            scaled[group.rows(m)] = self._rngs[m].uniform(-1.0, 1.0, shape)
        actions = np.clip(self._scale(scaled), self._low, self._high)
        return actions, scaled, None, None

    def value(self, obs: np.ndarray, members: np.ndarray) -> np.ndarray:
        """The soft state value (module docstring) of each row under its member's networks."""
        group = Members(members, self.k)
        padded = group.pad(th.as_tensor(obs, dtype=th.float32))
        return group.unpad(self._soft_value(padded, group.counts)).numpy().astype(np.float64)

    def values_all(self, obs: np.ndarray) -> np.ndarray:
        """(K, N): every member's soft value of the same N states."""
        x = th.as_tensor(obs, dtype=th.float32).expand(self.k, *obs.shape)
        return self._soft_value(x, np.full(self.k, len(obs))).numpy().astype(np.float64)

    def _soft_value(self, x: th.Tensor, counts: np.ndarray) -> th.Tensor:
        """(K, W) soft values of padded states (K, W, d); member m's first counts[m] are real."""
        samples = self.value_samples
        out = th.zeros(x.shape[:2])
        rows = max(_CHUNK_ROWS // samples, 1)  # states per member per pass: cache-sized
        alpha = self.alpha().view(-1, 1)
        with th.no_grad():
            for start in range(0, x.shape[1], rows):
                part = x[:, start : start + rows].repeat_interleave(samples, dim=1)
                real = np.clip(counts - start, 0, part.shape[1] // samples) * samples
                noise = th.zeros(*part.shape[:2], self.act_dim)
                for m in np.flatnonzero((real > 0) & self.alive):
                    noise[m, : real[m]] = self._draw(self._value_noise[m], real[m])
                action, log_prob = self._sample(part, noise)
                q = self.q(part, action).amin(dim=1)
                soft = (q - alpha * log_prob).view(self.k, -1, samples).mean(dim=2)
                out[:, start : start + soft.shape[1]] = soft
        return out

    def _draw(self, generator: th.Generator, rows: int) -> th.Tensor:
        return th.randn((int(rows), self.act_dim), generator=generator)

    def _head(self, obs: th.Tensor, flat: th.Tensor | None = None) -> tuple[th.Tensor, ...]:
        out = self.actor.forward(obs, flat)
        mean, log_std = out.split(self.act_dim, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def _sample(self, obs: th.Tensor, noise: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """A squashed-Gaussian action and its log-probability, as SB3's `action_log_prob`
        (the Gaussian log-density in its reparameterised form)."""
        mean, log_std = self._head(obs)
        action = th.tanh(mean + log_std.exp() * noise)
        log_prob = (-0.5 * noise.square() - log_std - _LOG_SQRT_2PI).sum(dim=-1)
        return action, log_prob - th.log(1.0 - action.square() + 1e-6).sum(dim=-1)

    def q(self, obs: th.Tensor, action: th.Tensor, flat: th.Tensor | None = None) -> th.Tensor:
        """(K, copies, B) Q values of every critic copy."""
        ones = obs.new_ones(()).expand(*obs.shape[:-1], 1)  # the first layer's bias input
        x = th.cat([obs, action, ones], dim=-1)
        copies = self.critic.copies
        x = x.unsqueeze(1).expand(-1, copies, -1, -1).reshape(-1, *x.shape[1:])
        return self.critic.forward(x, flat, ones=True).view(self.k, copies, -1)

    # -- learning

    def cooperate(
        self,
        next_controller: SACController,
        eta: float,
        where: Any = None,
        next_critic: str = "extended",
        potential: Any = None,
    ) -> None:
        """CCP's actor objective (btbench.sb3.cooperative): blend in Q_next, the extended critic
        or the next region's own (`next_critic`); `potential`: the next region's shaping
        potential (btbench.sb3.cooperative.Cooperation)."""
        self._cooperation = Cooperation(self, next_controller, eta, where, next_critic, potential)

    def train(self, replay: Replay, progress_remaining: float = 1.0) -> None:
        """Store each member's transitions; then `utd` gradient steps per new transition for
        each member past `learning_starts`, all members in one stacked step."""
        steps = np.zeros(self.k, dtype=np.int64)
        for m, rows in self.store(replay).items():
            if self.size[m] < self.learning_starts:
                continue
            self._credit[m] += self.utd * rows
            steps[m] = int(self._credit[m])
            self._credit[m] -= steps[m]
        for step in range(int(steps.max(initial=0))):
            active = steps > step
            self.update(None if active.all() else th.as_tensor(active))

    def store(self, replay: Replay) -> dict[int, int]:
        """Write each live member's rows into its replay ring (in `ReplayBuffer.add`'s order);
        the number of rows per member written."""
        written = {}
        for m in np.flatnonzero(self.alive):
            rows = np.flatnonzero(replay.members == m)
            if rows.size:
                self._extend(m, replay, rows)
                written[int(m)] = rows.size
        return written

    def transitions(self, m: int) -> list[np.ndarray]:
        """Member m's replay ring as stored, slot by slot: obs, actions, rewards, next obs,
        dones, forward crossings, boundary rewards (the filled slots only)."""
        data = self._data[m, : self.size[m]].numpy()
        o, a = self.obs_dim, self.act_dim
        obs, actions, rewards, next_obs, *flags = np.split(
            data, np.cumsum([o, a, 1, o, 1, 1]), axis=1
        )
        return [obs, actions, rewards[:, 0], next_obs, *(f[:, 0] for f in flags)]

    def update(self, active: th.Tensor | None = None) -> None:
        """One gradient step of SAC for the active members (all if None): entropy coefficient,
        critic, actor on the updated critic, Polyak target (SB3's `SAC.train` order)."""
        batch = self.sample(active)
        obs, actions, rewards, next_obs, dones = batch[:5]
        noise = self._noises(active, 2)
        actions_pi, log_prob = self._sample(obs, noise[0])
        if self.log_alpha is not None:
            alpha = self.log_alpha.detach().exp()
            shortfall = log_prob.detach() + self.target_entropy
            self.log_alpha.grad = -shortfall.mean(dim=1)  # of -(log_alpha * shortfall).mean()
            self.alpha_optimizer.step(active)
        else:
            alpha = self.fixed_alpha
        alpha = alpha.view(-1, 1)
        with th.no_grad():
            next_actions, next_log_prob = self._sample(next_obs, noise[1])
            next_q = self.q(next_obs, next_actions, self.target).amin(dim=1)
            target = rewards + (1.0 - dones) * self.gamma * (next_q - alpha * next_log_prob)
        current = self.q(obs, actions)
        critic_loss = 0.5 * (current - target.unsqueeze(1)).square().mean(dim=2).sum()
        self.critic.flat.grad = None
        critic_loss.backward()
        self.critic_optimizer.step(active)
        q_pi = self.q(obs, actions_pi, self.critic.flat.detach()).amin(dim=1)
        if self._cooperation is not None:
            self._cooperation.critic_step(self, batch, (next_actions, next_log_prob, alpha), active)
            q_pi = self._cooperation.actor_q(q_pi, obs, actions_pi, self)
        actor_loss = (alpha * log_prob - q_pi).mean(dim=1).sum()
        if actor_loss.requires_grad:  # False only where the actor is held fixed
            self.actor.flat.grad = None
            actor_loss.backward()
            self.actor_optimizer.step(active)
        with th.no_grad():
            moved = self.target.lerp(self.critic.flat, self.tau)
            if active is not None:
                moved = th.where(active.view(-1, 1), moved, self.target)
            self.target.copy_(moved)

    def sample(self, active: th.Tensor | None = None) -> list[th.Tensor]:
        """A minibatch per member from the filled part of its ring: (K, B, ...) obs, actions,
        rewards, next obs, dones, forward crossings, boundary rewards (rows of inactive members
        are slot 0)."""
        index = th.zeros(self.k, self.batch_size, dtype=th.int64)
        for m in range(self.k):
            if active is None or active[m]:
                high, size = int(self.size[m]), (self.batch_size,)
                th.randint(high, size, generator=self._index[m], out=index[m])
        index += self._ring_starts  # rows of the (K * capacity, width) view of the rings
        rows = self._data.view(-1, self._data.shape[-1]).index_select(0, index.view(-1))
        rows = rows.view(self.k, self.batch_size, -1)
        o, a = self.obs_dim, self.act_dim
        obs, actions, rewards, next_obs, *flags = rows.split([o, a, 1, o, 1, 1, 1], dim=-1)
        return [obs, actions, rewards.squeeze(-1), next_obs, *(f.squeeze(-1) for f in flags)]

    def _noises(self, active: th.Tensor | None, draws: int) -> list[th.Tensor]:
        """`draws` (K, B, act) noise tensors, each member's drawn in order from its stream."""
        out = [th.zeros(self.k, self.batch_size, self.act_dim) for _ in range(draws)]
        for m in range(self.k):
            if active is None or active[m]:
                for tensor in out:
                    th.randn(tensor.shape[1:], generator=self._noise[m], out=tensor[m])
        return out

    def _extend(self, m: int, replay: Replay, rows: np.ndarray) -> None:
        n = rows.size
        if n > self.capacity:
            raise ValueError(f"{n} transitions do not fit a replay buffer of {self.capacity}")
        columns = [
            replay.obs[rows],
            replay.actions[rows],
            replay.rewards[rows, None],
            replay.next_obs[rows],
            replay.dones[rows, None],
            replay.forward[rows, None],
            replay.bonus[rows, None],
        ]
        slots = (self._pos[m] + np.arange(n)) % self.capacity
        self._data.numpy()[m, slots] = np.concatenate(columns, axis=1)
        self._pos[m] = (self._pos[m] + n) % self.capacity
        self.size[m] = min(self.size[m] + n, self.capacity)

    def finite(self) -> np.ndarray:
        """(K,) whether each member's parameters are all finite."""
        ok = th.isfinite(self.actor.flat).all(dim=1) & th.isfinite(self.critic.flat).all(dim=1)
        if self.log_alpha is not None:
            ok &= th.isfinite(self.log_alpha)
        return ok.numpy()

    def member(self, m: int) -> SACMember:
        return SACMember(self, m)

    def save(self, m: int, path: str) -> None:
        """Member m's networks as an SB3 SAC model file (without a replay buffer)."""
        model = self.models[m]
        _store_actor(self.actor, m, model.actor)
        for c, q in enumerate(model.critic.q_networks):
            self.critic.store(m, c, _linears(q))
        if self.log_alpha is not None:
            with th.no_grad():
                model.log_ent_coef.copy_(self.log_alpha[m : m + 1])
        model.save(path, exclude=["replay_buffer"])


class SACMember:
    """One member of a SACController, as the evaluator and the report's composed policy use it."""

    def __init__(self, group: SACController, m: int) -> None:
        self.group, self.m = group, m
        self.model = group.models[m]

    def act(self, obs: np.ndarray, deterministic: bool = False, envs=None) -> tuple:
        return self.group.act(obs, np.full(len(obs), self.m), deterministic=deterministic)

    def value(self, obs: np.ndarray) -> np.ndarray:
        return self.group.value(obs, np.full(len(obs), self.m))

    def save(self, path: str) -> None:
        self.group.save(self.m, path)


def _actor(model: SAC, k: int) -> StackedMLP:
    linears = _actor_linears(model.actor)
    return StackedMLP([linears[0].in_features] + [lin.out_features for lin in linears], k)


def _critic(model: SAC, k: int) -> StackedMLP:
    q_networks = model.critic.q_networks
    linears = _linears(q_networks[0])
    sizes = [linears[0].in_features] + [lin.out_features for lin in linears]
    return StackedMLP(sizes, k, copies=len(q_networks))


def _linears(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def _actor_linears(actor: nn.Module) -> list[nn.Linear]:
    """The actor's hidden layers, then mu and log_std as one output layer (mean | log std)."""
    head = nn.Linear(actor.mu.in_features, 2 * actor.mu.out_features)
    with th.no_grad():
        head.weight.copy_(th.cat([actor.mu.weight, actor.log_std.weight]))
        head.bias.copy_(th.cat([actor.mu.bias, actor.log_std.bias]))
    return [*_linears(actor.latent_pi), head]


def _store_actor(stack: StackedMLP, m: int, actor: nn.Module) -> None:
    linears = _actor_linears(actor)
    stack.store(m, 0, linears)
    head, n = linears[-1], actor.mu.out_features
    with th.no_grad():
        actor.mu.weight.copy_(head.weight[:n]), actor.log_std.weight.copy_(head.weight[n:])
        actor.mu.bias.copy_(head.bias[:n]), actor.log_std.bias.copy_(head.bias[n:])


def _adam_kwargs(model: SAC) -> dict[str, Any]:
    kwargs = dict(model.policy.optimizer_kwargs)
    extra = set(kwargs) - {"betas", "eps"}
    if extra:
        raise SpecError(f"sac: the learner's Adam takes only betas and eps, not {sorted(extra)}")
    return kwargs


def _check_covered(model: SAC) -> None:
    """SpecError for a SAC setting whose update the learner does not implement."""
    rates = {model.lr_schedule(left) for left in (1.0, 0.5, 0.0)}
    space = model.observation_space
    policy = model.policy
    uncovered = {
        "use_sde (gSDE exploration)": model.use_sde,
        "a learning_rate schedule (it must be a constant)": len(rates) > 1,
        "target_update_interval other than 1": model.target_update_interval != 1,
        "n_steps other than 1 (n-step returns)": getattr(model, "n_steps", 1) != 1,
        "a replay_buffer_class": type(model.replay_buffer) is not ReplayBuffer,
        "optimize_memory_usage": model.replay_buffer.optimize_memory_usage,
        "share_features_extractor": policy.share_features_extractor,
        "batch normalisation": bool(model.batch_norm_stats),
        "an optimizer other than Adam": policy.optimizer_class is not th.optim.Adam,
        "an activation_fn other than ReLU": policy.net_args["activation_fn"] is not nn.ReLU,
        "observations other than a flat float32 box": not (
            isinstance(space, gym.spaces.Box)
            and len(space.shape) == 1
            and space.dtype == np.float32
        ),
    }
    for what, present in uncovered.items():
        if present:
            raise SpecError(f"sac: the learner does not support {what}")
