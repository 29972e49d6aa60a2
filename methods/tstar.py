"""`tstar`: terminal-state regularisation, after T-STAR (Lee, Lim, Gupta, Liu and Lim,
"Adversarial Skill Chaining for Long-Horizon Robot Manipulation via Terminal State
Regularization", CoRL 2021; what its code does: results/calibration/rivals.md, section 1).

Each boundary i -> i + 1 has a discriminator D on states, trained (least squares, with a
gradient penalty) to score 1 on the entry states of region i + 1's episodes that then succeeded
and 0 on region i's terminal states (the states its forward crossings reach). A crossing to s'
earns the local completion reward plus `weight * (1 - (clip(D(s'), 0, 1) - 1)^2)`: region i
is pulled towards the hand-over states from which the next region succeeds.

Simplified from the paper: no demonstrations (no imitation reward, no GAIL pre-training, no
buffers seeded with demo states), every region learns from scratch at once in one stream
instead of round-robin fine-tuning of pre-trained skills, region i + 1 is not reset to stored
terminal states of region i, and the discriminator learns in every chunk (not only while
region i + 1 trains). The exact backend has no hand-overs: there `tstar` is `local`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch as th

from btbench.errors import ParameterError
from btbench.method import Method, NextValue, param


@dataclass(frozen=True)
class TStarParams:
    weight: float = param(1.0, "scale of the discriminator bonus at a crossing (>= 0)")
    lr: float = param(1e-4, "the discriminator's Adam learning rate (> 0)")
    penalty: float = param(10.0, "weight of the gradient penalty on interpolates (>= 0)")
    minibatches: int = param(2, "discriminator minibatches per chunk (>= 1)")
    batch_size: int = param(128, "states per side of a minibatch (>= 1)")
    memory: int = param(10_000, "states kept per side (>= 1)")

    def __post_init__(self) -> None:
        checks = {
            "weight": math.isfinite(self.weight) and self.weight >= 0,
            "lr": math.isfinite(self.lr) and self.lr > 0,
            "penalty": math.isfinite(self.penalty) and self.penalty >= 0,
            "minibatches": self.minibatches >= 1,
            "batch_size": self.batch_size >= 1,
            "memory": self.memory >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ParameterError(f"tstar: {name} = {getattr(self, name)} is out of range")


class Discriminator:
    """D of one boundary of one seed: an MLP (256-256, tanh) on the state, one output."""

    def __init__(self, obs_dim: int, params: TStarParams, seed: int) -> None:
        self.params = params
        self.generator = th.Generator().manual_seed(seed)
        th_state = th.random.get_rng_state()
        th.manual_seed(seed)  # the initial weights, without touching the caller's stream
        self.net = th.nn.Sequential(
            th.nn.Linear(obs_dim, 256), th.nn.Tanh(), th.nn.Linear(256, 256), th.nn.Tanh(),
            th.nn.Linear(256, 1),
        )  # fmt: skip
        th.random.set_rng_state(th_state)
        self.optimizer = th.optim.Adam(self.net.parameters(), lr=params.lr)
        self.terminal: deque[np.ndarray] = deque(maxlen=params.memory)
        self.succeeded: deque[np.ndarray] = deque(maxlen=params.memory)

    def __getstate__(self) -> dict:  # a torch Generator does not pickle: its state does
        return {**self.__dict__, "generator": self.generator.get_state()}

    def __setstate__(self, state: dict) -> None:
        generator = th.Generator()
        generator.set_state(state["generator"])
        self.__dict__.update(state, generator=generator)

    def update(self, terminal: np.ndarray, succeeded: np.ndarray) -> None:
        self.terminal.extend(np.asarray(terminal, dtype=np.float32))
        self.succeeded.extend(np.asarray(succeeded, dtype=np.float32))
        if not self.terminal or not self.succeeded:
            return
        for _ in range(self.params.minibatches):
            fake, real = self._sample(self.terminal), self._sample(self.succeeded)
            loss = ((self.net(real) - 1) ** 2).mean() + (self.net(fake) ** 2).mean()
            loss = loss + self.params.penalty * self._gradient_penalty(real, fake)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()

    def _sample(self, memory: deque) -> th.Tensor:
        picks = th.randint(len(memory), (self.params.batch_size,), generator=self.generator)
        return th.as_tensor(np.stack([memory[i] for i in picks.tolist()]))

    def _gradient_penalty(self, real: th.Tensor, fake: th.Tensor) -> th.Tensor:
        mix = th.rand((len(real), 1), generator=self.generator)
        between = (mix * real + (1 - mix) * fake).requires_grad_(True)
        (grad,) = th.autograd.grad(self.net(between).sum(), between, create_graph=True)
        return ((grad.norm(dim=1) - 1) ** 2).mean()

    def score(self, states: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return self.net(th.as_tensor(np.asarray(states, dtype=np.float32)))[:, 0].numpy()

    def bonus(self, states: np.ndarray) -> np.ndarray:
        d = np.clip(self.score(states), 0.0, 1.0)
        return self.params.weight * (1.0 - (d - 1.0) ** 2)


class TStar(Method):
    """Local, plus a discriminator bonus for reaching states the next region succeeds from."""

    name = "tstar"
    Params = TStarParams

    def boundary_value(self, completion_reward: float, next_value: NextValue) -> float:
        return completion_reward

    def exit_model(self, obs_dim: int, seed: int) -> Discriminator:
        return Discriminator(obs_dim, self.params, seed)
