"""The cooperative-critic actor objective (Erskine et al. 2022, CCP) on the SAC learner.

SAC's actor loss reads min_i Q_i(s, a_pi) with actions that carry gradients from the actor;
cooperative-critic replaces it by eta * min_i Q_own_i + (1 - eta) * min_j Q_next_j. What
Q_next is at the current region's states, where the next agent never acts, is `next_critic`
(btbench.methods.cooperative_critic):

- "extended" (default, the tabular backend's definition): a critic of its own, fitted on the
  current region's replay by Bellman backups with the next region's value at forward crossings,
  target r + gamma * V_next(s') there (V_next the next region's soft value, min of its target
  twin critics at an action of its actor, minus its entropy term) and
  r + gamma * (min_j Q_next_j'(s', a') - alpha * log pi(a'|s')) elsewhere (a' from this
  region's actor, the Polyak target of this critic), where r is the step's reward without the
  local completion reward. It has SAC's twin critics, starts as this region's critic, and learns
  at the own critic's rate and Polyak rate, in the same gradient steps;
- "next-replay": the next region's own critic as that region trains it, on its own replay only:
  the actor reads it at states it was never fitted on.

Where the task shapes its region rewards with a potential (EnvTask.region_potential), the
next region's critic learns the shaped Q_next - Phi_next, so V_next at a crossing is read with
Phi_next(s') added back (as vf-chained's boundary value): the extended critic backs up the next
region's value of the unshaped reward. "next-replay" reads Q_next at the actor's own states,
where the missing Phi_next(s) does not depend on the action: the actor's gradient is the same.

Either way Q_next enters the actor's loss with detached parameters: the actor's gradient flows
through the actions, never into a critic's parameters, and no gradient reaches the next
region. The own critic's loss is unchanged, and with eta = 1 the update is exactly SAC's own
(no extended critic is built). Because eta >= 0, min_i(eta * Q_i + c) = eta * min_i Q_i + c, so
blending each of SAC's twin critics with the same Q_next term is the same objective.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch as th

from btbench.method import NEXT_CRITICS

BlendMask = Callable[[th.Tensor], th.Tensor]  # obs (N, d) -> bool (N,): where to blend


def blend(
    q_own: th.Tensor, q_next: th.Tensor, obs: th.Tensor, eta: float, where: BlendMask | None
) -> th.Tensor:
    """(K, B) eta * q_own + (1 - eta) * q_next; eta = 1 outside `where(obs)` when given."""
    weight = th.full_like(q_own, eta)
    if where is not None:
        inside = where(obs.reshape(-1, obs.shape[-1])).reshape(q_own.shape)
        weight = th.where(inside, weight, th.ones_like(weight))
    return weight * q_own + (1.0 - weight) * q_next


class Cooperation:
    """One region's cooperative objective (module docstring): `own` and `next_controller` are
    the SAC learners of this region and the next, over the same seeds."""

    def __init__(
        self,
        own: Any,
        next_controller: Any,
        eta: float,
        where: BlendMask | None = None,
        next_critic: str = "extended",
        potential: Callable[[th.Tensor], th.Tensor] | None = None,
    ) -> None:
        if not 0.0 <= eta <= 1.0:
            raise ValueError(f"eta must be in [0, 1], got {eta}")
        if next_critic not in NEXT_CRITICS:
            raise ValueError(
                f"next_critic must be one of {list(NEXT_CRITICS)}, got {next_critic!r}"
            )
        self.next, self.eta, self.where, self.next_critic = next_controller, eta, where, next_critic
        self.potential = potential  # obs (K, B, d) -> (K, B) the next region's Phi
        self.extended = next_critic == "extended" and eta < 1.0
        if self.extended:
            self.flat = own.critic.flat.detach().clone().requires_grad_(True)
            self.target = self.flat.detach().clone()
            optimizer = own.critic_optimizer
            self.optimizer = type(optimizer)(
                [self.flat], optimizer.lr, optimizer.betas, optimizer.eps
            )
            # V_next's actions at crossings: a stream per member, apart from the learners' own.
            self.noise = [th.Generator().manual_seed(seed + 2**50) for seed in own.seeds]

    def critic_step(self, own: Any, batch: list[th.Tensor], after: tuple, active) -> None:
        """One gradient step of the extended critic on the minibatch `batch` (obs, actions,
        rewards, next obs, dones, forward crossings, completion rewards) of the own update;
        `after` = (this actor's next actions, their log-probabilities, alpha (K, 1))."""
        if not self.extended:
            return
        obs, actions, rewards, next_obs, dones, forward, completion = batch
        next_actions, next_log_prob, alpha = after
        with th.no_grad():
            inside = own.q(next_obs, next_actions, self.target).amin(dim=1)
            soft_inside = inside - alpha * next_log_prob
            v_next = self._next_value(next_obs, active)
            continued = (1.0 - dones) * soft_inside + forward * v_next
            target = rewards - completion + own.gamma * continued
        current = own.q(obs, actions, self.flat)
        loss = 0.5 * (current - target.unsqueeze(1)).square().mean(dim=2).sum()
        self.flat.grad = None
        loss.backward()
        self.optimizer.step(active)
        with th.no_grad():
            moved = self.target.lerp(self.flat, own.tau)
            if active is not None:
                moved = th.where(active.view(-1, 1), moved, self.target)
            self.target.copy_(moved)

    def _next_value(self, obs: th.Tensor, active) -> th.Tensor:
        """(K, B) the next region's soft value at `obs`: one action of its actor per row, plus
        its shaping potential there (zero without one)."""
        nxt = self.next
        noise = th.zeros(*obs.shape[:2], nxt.act_dim)
        for m in range(nxt.k):
            if active is None or active[m]:
                th.randn(noise.shape[1:], generator=self.noise[m], out=noise[m])
        action, log_prob = nxt._sample(obs, noise)
        q = nxt.q(obs, action, nxt.target).amin(dim=1)
        value = q - nxt.alpha().view(-1, 1) * log_prob
        return value if self.potential is None else value + self.potential(obs)

    def actor_q(self, q_own: th.Tensor, obs: th.Tensor, actions: th.Tensor, own: Any) -> th.Tensor:
        """(K, B) the blended Q of the actor's objective at the actor's actions."""
        if self.extended:
            q_next = own.q(obs, actions, self.flat.detach()).amin(dim=1)
        else:
            q_next = self.next.q(obs, actions, self.next.critic.flat.detach()).amin(dim=1)
        return blend(q_own, q_next, obs, self.eta, self.where)
