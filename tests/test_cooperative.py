"""The cooperative-critic actor objective on the SAC learner (btbench.sb3.cooperative)."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from btbench.sb3.cooperative import blend
from btbench.sb3.sac import SACController
from btbench.tasks.pushbox import ENV_ID


def controllers_with_data(random_replay, seeds: tuple[int, ...]) -> list[SACController]:
    """One-seed SAC learners on push-box's spaces, each with the same 1024 replay rows."""
    env = gym.make(ENV_ID)
    rows = random_replay(np.random.default_rng(0), 1024, obs_dim=env.observation_space.shape[0])
    out = []
    for seed in seeds:
        controller = SACController(
            env.observation_space, env.action_space, {"batch_size": 64}, [seed]
        )
        controller.store(rows)
        out.append(controller)
    return out


def steps(controller: SACController, n: int) -> None:
    for _ in range(n):
        controller.update()


def test_the_update_keeps_the_next_critic_and_is_sac_at_eta_one(random_replay):
    """The next critic stays as it was (it is evaluated with detached parameters and is none
    of this learner's), and eta = 1 trains bit for bit as the plain learner does."""
    blended, plain, other = controllers_with_data(random_replay, (0, 0, 1))
    next_before = other.critic.flat.detach().clone()
    blended.cooperate(other, eta=1.0)
    for controller in (blended, plain):
        steps(controller, 20)
    assert th.equal(other.critic.flat, next_before) and other.critic.flat.grad is None
    for name in ("actor", "critic"):
        assert th.equal(getattr(blended, name).flat, getattr(plain, name).flat)
    assert th.equal(blended.target, plain.target)
    cooperative, alone = controllers_with_data(random_replay, (0, 0))
    cooperative.cooperate(other, eta=0.5)
    for controller in (cooperative, alone):
        steps(controller, 20)
    assert not th.equal(cooperative.actor.flat, alone.actor.flat)
    assert th.equal(other.critic.flat, next_before) and other.critic.flat.grad is None


def test_the_next_region_still_trains_its_own_critic(random_replay):
    own, other = controllers_with_data(random_replay, (0, 1))
    own.cooperate(other, eta=0.5)
    before = other.critic.flat.detach().clone()
    steps(other, 5)
    assert not th.equal(other.critic.flat, before)


def test_blend_is_the_mixture_and_only_where_asked(random_replay):
    own, other = controllers_with_data(random_replay, (0, 1))
    obs = th.as_tensor(np.random.default_rng(2).uniform(-1, 1, (1, 64, 8)), dtype=th.float32)
    actions = th.zeros(1, 64, 2, requires_grad=True)
    q_own = own.q(obs, actions).amin(dim=1)
    q_next = other.q(obs, actions).amin(dim=1)
    th.testing.assert_close(blend(q_own, obs, actions, other, 0.25), 0.25 * q_own + 0.75 * q_next)

    def outside(o: th.Tensor) -> th.Tensor:
        return o[:, 0] > 0

    q = blend(q_own, obs, actions, other, 0.0, where=outside)
    inside = obs[..., 0] > 0
    assert th.equal(q[~inside], q_own[~inside])
    th.testing.assert_close(q[inside], q_next[inside])


def test_eta_outside_the_unit_interval_is_rejected(random_replay):
    own, other = controllers_with_data(random_replay, (0, 1))
    with pytest.raises(ValueError, match=r"eta must be in \[0, 1\]"):
        own.cooperate(other, eta=1.5)
