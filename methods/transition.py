"""`transition`: transition policies with a proximity reward, after Lee, Sun, Somasundaram, Hu
and Lim, "Composing Complex Skills by Learning Transition Policies", ICLR 2019 (what its code
does: results/calibration/rivals.md, section 2).

Each boundary i -> i + 1 gets a controller of its own, the transition policy, that acts for
`steps` steps after every forward crossing into region i + 1 and then hands over to region
i + 1's controller (btbench.sb3.stream). Its reward comes from a proximity predictor P of
that boundary (an MLP, 2 x 96 ReLU, output clipped to [0, 1]), regressed by least squares on
the states of finished transition runs: a run after which region i + 1 succeeded gives the
state d steps before its hand-over the target `decay`^d (1 at the hand-over), a run after which
it failed gives 0 to all its states. Per step the transition policy earns P(s') - P(s); at the
hand-over it earns P(s') more; a run that completes region i + 1 itself earns 1 more (P's
most). The regions' own controllers learn as `local` does.

Simplified from the paper: the primitives (the regions' controllers) are not pre-trained and
frozen but learn at once beside the transition policies in one stream; no learned termination
(the source samples it from a second head, within 100 steps): a run hands over after `steps`
steps or ends when it leaves region i + 1; P sees raw observations (no running normalisation),
and its success targets come from the hand-overs only (the source also collects 1-targets from
the primitive's own successful runs); the meta-policy is the BT, as the source's oracle. The
exact backend has no hand-overs: there `transition` is `local`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch as th

from btbench.errors import ParameterError
from btbench.method import HANDED_OVER, LEFT_FORWARD, Method, NextValue, param


@dataclass(frozen=True)
class TransitionParams:
    steps: int = param(20, "steps a transition policy acts after each crossing (>= 1)")
    decay: float = param(0.95, "proximity target decay^d, d steps before a hand-over (0, 1]")
    lr: float = param(1e-4, "the proximity predictor's Adam learning rate (> 0)")
    minibatches: int = param(2, "proximity minibatches per chunk (>= 1)")
    batch_size: int = param(64, "states per side (success, failure) of a minibatch (>= 1)")
    memory: int = param(20_000, "states kept per side (>= 1)")

    def __post_init__(self) -> None:
        checks = {
            "steps": self.steps >= 1,
            "decay": math.isfinite(self.decay) and 0 < self.decay <= 1,
            "lr": math.isfinite(self.lr) and self.lr > 0,
            "minibatches": self.minibatches >= 1,
            "batch_size": self.batch_size >= 1,
            "memory": self.memory >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ParameterError(f"transition: {name} = {getattr(self, name)} is out of range")


class Proximity:
    """P of one boundary of one seed: how close a state is to a hand-over region i + 1 then
    completes (btbench.method.TransitionModel)."""

    def __init__(self, obs_dim: int, params: TransitionParams, seed: int) -> None:
        self.params = params
        self.rng = np.random.default_rng(seed)
        with th.random.fork_rng():  # the initial weights, without touching the caller's stream
            th.manual_seed(seed)
            self.net = th.nn.Sequential(
                th.nn.Linear(obs_dim, 96), th.nn.ReLU(), th.nn.Linear(96, 96), th.nn.ReLU(),
                th.nn.Linear(96, 1),
            )  # fmt: skip
        self.optimizer = th.optim.Adam(self.net.parameters(), lr=params.lr, betas=(0.5, 0.999))
        # (state, target) pairs: of runs that succeeded, and of runs that failed (target 0)
        self.success: deque[tuple[np.ndarray, float]] = deque(maxlen=params.memory)
        self.failure: deque[tuple[np.ndarray, float]] = deque(maxlen=params.memory)

    def update(self, runs: list[tuple[np.ndarray, bool]]) -> None:
        for states, succeeded in runs:
            if succeeded:
                targets = self.params.decay ** np.arange(len(states))[::-1]
                self.success.extend(zip(states, targets, strict=True))
            else:
                self.failure.extend((s, 0.0) for s in states)
        sides = [side for side in (self.success, self.failure) if side]
        for _ in range(self.params.minibatches if sides else 0):
            loss = sum(self._loss(side) for side in sides)
            self.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.net.parameters(), 10.0)
            self.optimizer.step()

    def _loss(self, side: deque) -> th.Tensor:
        picks = self.rng.integers(len(side), size=self.params.batch_size)
        states = th.as_tensor(np.stack([side[i][0] for i in picks]), dtype=th.float32)
        targets = th.as_tensor([side[i][1] for i in picks], dtype=th.float32)
        return ((self.net(states)[:, 0] - targets) ** 2).mean()

    def proximity(self, states: np.ndarray) -> np.ndarray:
        with th.no_grad():
            out = self.net(th.as_tensor(np.asarray(states, dtype=np.float32)))[:, 0].numpy()
        return np.clip(out, 0.0, 1.0)

    def reward(self, obs: np.ndarray, next_obs: np.ndarray, outcome: np.ndarray) -> np.ndarray:
        before, after = self.proximity(obs), self.proximity(next_obs)
        return after - before + (outcome == HANDED_OVER) * after + (outcome == LEFT_FORWARD)


class Transition(Method):
    """Local regions, plus a transition policy per boundary paid by a learned proximity."""

    name = "transition"
    Params = TransitionParams

    def boundary_value(self, completion_reward: float, next_value: NextValue) -> float:
        return completion_reward

    def transition_steps(self) -> int:
        return self.params.steps

    def transition_model(self, obs_dim: int, seed: int) -> Proximity:
        return Proximity(obs_dim, self.params, seed)
