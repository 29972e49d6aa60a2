"""The cooperative-critic actor objective (Erskine et al. 2022, CCP) on the SAC learner.

SAC's actor loss reads min_i Q_i(s, a_pi) with actions that carry gradients from the actor;
cooperative-critic replaces it by eta * min_i Q_own_i + (1 - eta) * min_j Q_next_j, Q_next
from the next region's critic held fixed: it is evaluated with detached parameters, so the
actor's gradient flows through the actions into Q_next but never into the next critic's
parameters, while the next region keeps training that critic on its own replay only: the
states of the current region, where the actor reads Q_next, are never among its training
data (unlike the tabular backend's Q_next, see btbench.methods.cooperative_critic). The
critic's own loss (on replay actions) is unchanged. With eta = 1 the actor loss is exactly
SAC's own.

Because eta >= 0, min_i(eta * Q_i + c) = eta * min_i Q_i + c, so blending each of SAC's twin
critics with the same Q_next term is the same objective.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch as th

BlendMask = Callable[[th.Tensor], th.Tensor]  # obs (N, d) -> bool (N,): where to blend


def blend(
    q_own: th.Tensor,
    obs: th.Tensor,
    actions: th.Tensor,
    next_controller: Any,
    eta: float,
    where: BlendMask | None = None,
) -> th.Tensor:
    """(K, B) blended Q of the actor's objective; eta = 1 outside `where(obs)` when given.
    `next_controller` is the next region's SAC learner over the same seeds."""
    frozen = next_controller.critic.flat.detach()
    q_next = next_controller.q(obs, actions, frozen).amin(dim=1)
    weight = th.full_like(q_own, eta)
    if where is not None:
        inside = where(obs.reshape(-1, obs.shape[-1])).reshape(q_own.shape)
        weight = th.where(inside, weight, th.ones_like(weight))
    return weight * q_own + (1.0 - weight) * q_next
