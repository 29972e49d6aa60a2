"""The cooperative-critic actor objective (Erskine et al. 2022, CCP) on SB3's SAC.

SAC's update (SB3's `SAC.train` and the learner's `SACUpdate` alike) computes its actor loss
from `model.critic(obs, actions_pi)`, with actions that carry gradients from the actor, and its
critic loss from the own critic on replay actions, which do not. `BlendedCritic` stands in for
`model.critic`: on the actor's path it returns eta * Q_own + (1 - eta) * Q_next, Q_next from the
next region's critic, frozen: it is called with detached copies of its parameters
(`torch.func.functional_call`), so the actor's gradient flows through the actions into Q_next
but never into the next critic's parameters, while the next region keeps training that critic on
its own; it is not a parameter of this model, so neither the optimizer nor the target update
touch it. On the critic's path it is the own critic unchanged. With eta = 1 the actor loss is
exactly SAC's own.

Because eta >= 0, min_i(eta * Q_i + c) = eta * min_i Q_i + c, so blending each of SAC's twin
critics with the same Q_next term gives eta * min_i Q_own_i + (1 - eta) * min_j Q_next_j.
"""

from __future__ import annotations

from collections.abc import Callable

import torch as th
from stable_baselines3 import SAC
from torch import nn

BlendMask = Callable[[th.Tensor], th.Tensor]  # obs -> bool: where to blend (else eta = 1)


class BlendedCritic(nn.Module):
    def __init__(
        self, own: nn.Module, next_critic: nn.Module, eta: float, where: BlendMask | None = None
    ) -> None:
        super().__init__()
        if not 0.0 <= eta <= 1.0:
            raise ValueError(f"eta must be in [0, 1], got {eta}")
        self.own = own
        self.eta = eta
        self.where = where
        self._next = (next_critic,)  # a tuple: not registered as a submodule or parameter

    @property
    def optimizer(self) -> th.optim.Optimizer:
        return self.own.optimizer

    @property
    def next_critic(self) -> nn.Module:
        return self._next[0]

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        own = self.own(obs, actions)
        if not actions.requires_grad:  # the critic loss on replay actions: own critic only
            return own
        frozen = {k: v.detach() for k, v in self.next_critic.named_parameters()}
        q_next = th.func.functional_call(self.next_critic, frozen, (obs, actions))
        q_next = th.min(th.cat(q_next, dim=1), dim=1, keepdim=True)[0]
        eta = th.full_like(q_next, self.eta)
        if self.where is not None:
            eta = th.where(self.where(obs).reshape(-1, 1), eta, th.ones_like(eta))
        return tuple(eta * q + (1.0 - eta) * q_next for q in own)


def make_cooperative(
    model: SAC, next_critic: nn.Module, eta: float, where: BlendMask | None = None
) -> SAC:
    """Give `model` the cooperative actor objective; its own critic and training are unchanged."""
    model.critic = BlendedCritic(model.policy.critic, next_critic, eta, where)
    return model
