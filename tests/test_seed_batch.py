"""Seed batching in the sb3 backend: seed k trained in a group is the experiment seed k is alone
(same layouts, initial weights, minibatches and noise), and one seed's divergence ends that
seed only."""

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th

from btbench import registry
from btbench.sb3 import train as training
from btbench.sb3.learners import Replay
from btbench.sb3.sac import SACController
from btbench.sb3.train import Budget, TrainingDiverged, train_group

SAC_BUDGET = {
    "steps": 512,
    "n_envs": 4,
    "n_steps": 32,
    "checkpoints": 2,
    "sac": {"learning_starts": 128, "utd": 0.25, "batch_size": 32, "value_samples": 2},
}
PPO_BUDGET = {"steps": 512, "n_envs": 4, "n_steps": 64, "checkpoints": 2, "ppo": {"batch_size": 64}}


def run(method: str, seeds: list[int], budget: dict, algorithm: str, given=()) -> list:
    task = registry.task("pushbox")
    rules = registry.method_class(method)()
    return train_group(task, rules, given, Budget.from_dict(budget), seeds, False, algorithm)


def assert_same_run(grouped, alone) -> None:
    """Same training episodes and curves; value estimates and networks within float rounding."""
    for name in ("curves", "episodes"):
        a, b = getattr(grouped, name), getattr(alone, name)
        assert len(a) > 0
        pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-5, atol=1e-6)
    for a, b in zip(grouped.probes["values"], alone.probes["values"], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    probe = registry.task("pushbox").probe_observations()[:64]
    for region in alone.controllers:
        actions = [
            t.controllers[region].act(probe, deterministic=True)[0] for t in (grouped, alone)
        ]
        np.testing.assert_allclose(*actions, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    ("method", "algorithm", "budget", "given"),
    [
        ("vf-chained", "sac", SAC_BUDGET, ()),
        ("local", "ppo", PPO_BUDGET, ("push-manual",)),
    ],
)
def test_a_seed_trained_in_a_group_is_the_seed_trained_alone(method, algorithm, budget, given):
    """SAC: stacked networks; PPO: SB3's own update per member, each with its random state
    (here with the given Push (Manual), whose critic learns by policy evaluation)."""
    grouped = run(method, [4, 7], budget, algorithm, given)
    (alone,) = run(method, [7], budget, algorithm, given)
    assert_same_run(grouped[1], alone)
    assert not grouped[0].episodes.equals(grouped[1].episodes)  # other layouts, other seeds


def test_stacked_gradient_steps_match_one_seed_and_skip_inactive_members(random_replay):
    space = gym.spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
    rng = np.random.default_rng(0)
    rows = [random_replay(rng, 256, obs_dim=5, act_dim=5, done_rate=0.1) for _ in range(3)]
    group = SACController(space, space, {"batch_size": 32}, seeds=[1, 3, 5])
    alone = SACController(space, space, {"batch_size": 32}, seeds=[3])
    stacked = Replay(
        *(np.concatenate(c) for c in zip(*(vars(r).values() for r in rows), strict=True))
    )
    stacked.members[:] = np.repeat([0, 1, 2], 256)
    group.store(stacked)
    alone.store(rows[1])
    th.testing.assert_close(group.actor.flat[1], alone.actor.flat[0], rtol=0, atol=0)
    for _ in range(3):
        group.update()
        alone.update()
    for name in ("actor", "critic"):
        mine, theirs = getattr(group, name).flat[1], getattr(alone, name).flat[0]
        th.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)
    before = [group.actor.flat.detach().clone(), group.target.clone(), group.log_alpha.clone()]
    moments = group.actor_optimizer.exp_avg[0].clone()
    group.update(th.tensor([True, False, True]))
    after = [group.actor.flat, group.target, group.log_alpha]
    for old, new in zip(before, after, strict=True):
        assert th.equal(old[1], new[1]) and not th.equal(old[0], new[0])
    assert th.equal(group.actor_optimizer.exp_avg[0][1], moments[1])
    assert group.actor_optimizer.steps.tolist() == [4, 3, 4]


def test_a_diverging_seed_fails_alone_and_the_others_go_on(monkeypatch):
    """Seed 5's networks are made NaN when built: its run ends with TrainingDiverged naming it;
    seeds 4 and 6 finish as they would alone."""

    class Poisoned(SACController):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            if len(self.models) == 3:
                with th.no_grad():
                    self.actor.flat[1] = float("nan")

    monkeypatch.setattr(training, "SACController", Poisoned)
    results = run("local", [4, 5, 6], SAC_BUDGET, "sac")
    assert isinstance(results[1], TrainingDiverged)
    assert "(seed 5)" in str(results[1]) and "pushbox region" in str(results[1])
    for m, seed in ((0, 4), (2, 6)):
        (alone,) = run("local", [seed], SAC_BUDGET, "sac")
        assert_same_run(results[m], alone)
