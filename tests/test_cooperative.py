"""The cooperative-critic actor objective on SAC (issue 4 groundwork)."""

from copy import deepcopy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC

from btbench.sb3.cooperative import BlendedCritic, make_cooperative
from btbench.sb3.sac import SACController, _extend
from btbench.tasks.pushbox import ENV_ID


def sac(seed: int) -> SAC:
    return SAC("MlpPolicy", gym.make(ENV_ID), learning_starts=0, seed=seed, device="cpu")


def actor_loss(model: SAC, obs: th.Tensor) -> th.Tensor:
    actions, log_prob = model.actor.action_log_prob(obs)
    q = th.min(th.cat(model.critic(obs, actions), dim=1), dim=1, keepdim=True)[0]
    return (model.ent_coef_tensor * log_prob.reshape(-1, 1) - q).mean()


@pytest.fixture
def obs():
    return th.as_tensor(np.random.default_rng(0).uniform(-1, 1, (64, 8)), dtype=th.float32)


def test_eta_one_gives_the_own_critic_actor_loss(obs):
    own, other = sac(0), sac(1)
    for model in (own, other):
        model.ent_coef_tensor = th.tensor(0.1)
    th.manual_seed(0)
    plain = actor_loss(own, obs)
    make_cooperative(own, other.policy.critic, eta=1.0)
    th.manual_seed(0)
    assert th.equal(actor_loss(own, obs), plain)


def test_blend_sends_no_gradient_into_the_frozen_next_critic(obs):
    own, other = sac(0), sac(1)
    own.ent_coef_tensor = th.tensor(0.1)
    make_cooperative(own, other.policy.critic, eta=0.5)
    actor_loss(own, obs).backward()
    assert all(p.grad is None for p in other.policy.critic.parameters())
    assert all(p.grad is not None for p in own.actor.parameters())
    # The next critic is no parameter of this model: optimizer and target updates skip it.
    assert {id(p) for p in own.critic.parameters()} == {
        id(p) for p in own.policy.critic.parameters()
    }


def test_the_next_region_still_trains_its_own_critic():
    own, other = sac(0), sac(1)
    make_cooperative(own, other.policy.critic, eta=0.5)
    assert all(p.requires_grad for p in other.policy.critic.parameters())
    before = {k: v.clone() for k, v in other.policy.critic.state_dict().items()}
    other.learn(100)
    after = other.policy.critic.state_dict()
    assert any(not th.equal(before[k], after[k]) for k in before)


def test_training_steps_leave_the_next_critic_unchanged():
    own, other = sac(0), sac(1)
    make_cooperative(own, other.policy.critic, eta=0.25)
    before = {k: v.clone() for k, v in other.policy.critic.state_dict().items()}
    own_before = {k: v.clone() for k, v in own.policy.critic.state_dict().items()}
    own.learn(100)  # collects 100 steps and trains on them through SAC.train
    after = other.policy.critic.state_dict()
    assert all(th.equal(before[k], after[k]) for k in before)
    assert any(not th.equal(own_before[k], v) for k, v in own.policy.critic.state_dict().items())


def test_blend_only_where_asked(obs):
    own, other = sac(0), sac(1)
    blended = BlendedCritic(
        own.policy.critic, other.policy.critic, 0.0, where=lambda o: o[:, 0] > 0
    )
    actions = th.zeros(len(obs), 2, requires_grad=True)
    q = blended(obs, actions)[0]
    plain = own.policy.critic(obs, actions)[0]
    outside = obs[:, 0] <= 0
    assert th.equal(q[outside], plain[outside])
    assert not th.equal(q[~outside], plain[~outside])


def test_eta_outside_the_unit_interval_is_rejected():
    own, other = sac(0), sac(1)
    with pytest.raises(ValueError, match=r"eta must be in \[0, 1\]"):
        make_cooperative(own, other.policy.critic, eta=1.5)


def controllers_with_data(random_replay, seeds: tuple[int, ...]) -> list[SACController]:
    env = gym.make(ENV_ID)
    rng = np.random.default_rng(0)
    n = 1024
    rows = random_replay(rng, n, obs_dim=env.observation_space.shape[0])
    out = []
    for seed in seeds:
        spaces = (env.observation_space, env.action_space)
        controller = SACController(*spaces, {"batch_size": 64}, seed)
        _extend(controller.buffer, rows)
        out.append(controller)
    return out


def test_the_training_update_keeps_the_next_critic_and_is_sac_at_eta_one(random_replay):
    """Through the update the runner uses (SACUpdate): the next critic stays as it was, and
    eta = 1 trains bit for bit as the plain controller does."""
    blended, plain, other = controllers_with_data(random_replay, (0, 0, 1))
    next_before = deepcopy(other.policy.critic.state_dict())
    make_cooperative(blended.model, other.policy.critic, eta=1.0)
    for controller in (blended, plain):
        th.manual_seed(0)
        controller.update(20)
    assert all(th.equal(v, next_before[k]) for k, v in other.policy.critic.state_dict().items())
    for name in ("actor", "critic", "critic_target"):
        mine, theirs = (getattr(c.model.policy, name).state_dict() for c in (blended, plain))
        assert all(th.equal(mine[k], theirs[k]) for k in mine)
    cooperative, alone = controllers_with_data(random_replay, (0, 0))
    make_cooperative(cooperative.model, other.policy.critic, eta=0.5)
    for controller in (cooperative, alone):
        th.manual_seed(0)
        controller.update(20)
    assert not th.equal(cooperative.policy.actor.mu.weight, alone.policy.actor.mu.weight)
    assert all(th.equal(v, next_before[k]) for k, v in other.policy.critic.state_dict().items())
