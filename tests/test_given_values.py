"""Given controllers' values fitted where vf-chained reads them (issue 22, item 2): the shared
stream's Monte Carlo bookkeeping of hand-over episodes against an independent rollout, and the
fitted value at held-out hand-over states against the controller's Monte Carlo returns."""

import numpy as np
import pytest

from btbench import registry
from btbench.sb3.handover import handover_returns, value_error
from btbench.sb3.stream import SharedStream
from btbench.sb3.train import Budget, _rewards, train

HELD_OUT = list(range(50_000, 50_300))  # layouts no training stream starts from
# Frequent small updates: the critic gets about 2,000 gradient steps from 50k env steps per
# region (a nightly run's given stage gets several times more from its 1.5M).
FIT = Budget(steps=50_000, n_envs=16, n_steps=8, checkpoints=1, eval_episodes=0)


class _Scripted:
    """A deterministic given controller as the stream sees it, with a value of zero."""

    given, on_policy, gamma, gae_lambda = True, True, 0.99, 0.95

    def __init__(self, act):
        self.act_obs = act

    def act(self, obs, members, envs=None, deterministic=False):
        actions = self.act_obs(obs)
        zeros = np.zeros(len(obs))
        return actions, actions, zeros, zeros.astype(np.float32)

    def value(self, obs, members):
        return np.zeros(len(obs))


def test_the_stream_records_hand_over_returns_as_an_independent_rollout():
    task = registry.task("pushbox-v1")
    given = task.given_controllers
    acts = {0: given["noisy-move-to"].act, 1: given["push-manual"].act}
    stream = SharedStream(
        task,
        {r: _Scripted(act) for r, act in acts.items()},
        task.region_of,
        rewards=_rewards(task, monolithic=False),
        boundary_value=lambda r, obs, members: np.full(len(obs), task.local_completion_reward),
        n_envs=8,
        seeds=[0],  # slot i's first episode is layout seed i
    )
    recorded = []
    for _ in range(6):
        stream.collect(250)
        recorded.append(stream.take_entries().get(1))
    obs, returns = (np.concatenate([r[k] for r in recorded if r is not None]) for k in (0, 1))
    entry, truth = handover_returns(task, acts, 1, list(range(8)), 0.99)
    assert len(entry) >= 6  # most of the 8 first episodes hand over and end in time
    for state, value in zip(entry, truth, strict=True):
        match = np.flatnonzero((obs == state).all(axis=1))
        assert match.size == 1, "each first hand-over is recorded once"
        assert returns[match[0]] == pytest.approx(value, abs=1e-9)
    assert not np.allclose(truth, truth[0])  # returns that differ: the check can tell them apart


def _fit_and_check(task_name: str, given: tuple[str, ...]) -> tuple[dict, dict]:
    task = registry.task(task_name)
    local = registry.method_class("local")()
    trained = train(task, local, given, FIT, seed=0, progress=False)
    region = task.n_regions - 1
    acts = {r: task.given_controllers[g].act for r, g in enumerate(given)}
    entry, returns = handover_returns(task, acts, region, HELD_OUT, task.gamma)
    fitted = value_error(trained.controllers[region].value(entry), returns)
    constant = value_error(np.full(len(returns), returns.mean()), returns)
    return fitted, constant


def test_push_manual_value_at_held_out_hand_overs_matches_its_returns():
    fitted, constant = _fit_and_check("pushbox-v1", ("noisy-move-to", "push-manual"))
    assert fitted["entries"] >= 100
    # As an expected return (the mean return of the states it values alike, by deciles of V)
    # within 10% of the returns' range; and it tells the hand-overs apart: Push (Manual) fails
    # from fast, badly aimed arrivals, what vf-chained's Move To is to learn to avoid (TD on
    # the stream's visits alone: skill 0.20 at this budget, results/calibration/given-values.md).
    assert fitted["calibration"] <= 0.10, fitted
    assert fitted["skill"] > 0.4 and fitted["mae"] < constant["mae"], (fitted, constant)


METAWORLD = [
    ("metaworld-push", ("degraded-reach", "scripted")),
    ("metaworld-push", ("degraded-reach", "degraded")),
    ("metaworld-pick-place", ("degraded-reach", "degraded-grasp", "scripted")),
    ("metaworld-pick-place", ("degraded-reach", "degraded-grasp", "degraded")),
    ("metaworld-drawer-open", ("degraded-reach", "scripted")),
    ("metaworld-drawer-open", ("degraded-reach", "degraded")),
]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("task_name", "given"), METAWORLD, ids=lambda x: "-".join(x) if isinstance(x, tuple) else x
)
def test_metaworld_expert_values_at_held_out_hand_overs_match_their_returns(task_name, given):
    fitted, _ = _fit_and_check(task_name, given)
    assert fitted["entries"] >= 100
    # As an expected return within 10% of the returns' range (TD alone: 0.18 on push-v3's
    # scripted expert at this budget). An expert's returns from its hand-overs are nearly
    # all alike but for a few failures, so no per-state skill is asked here.
    assert fitted["calibration"] <= 0.10, fitted
