"""The sb3 backend: restriction termination in the shared stream, determinism, divergence,
and the push-box suite's smoke tier end to end."""

import dataclasses
import gc
import json
import weakref

import numpy as np
import pandas as pd
import pytest
import torch as th

from btbench import check, registry
from btbench.cli import main
from btbench.errors import SpecError
from btbench.sb3.learners import GivenController, PPOController, SeedGroup
from btbench.sb3.stream import SharedStream
from btbench.sb3.train import Budget, TrainingDiverged, train
from btbench.storage import complete_runs, read_manifest
from btbench.task import EnvGivenController

TASK = registry.task("pushbox")


def constant(action):
    return EnvGivenController("move to", lambda obs: np.tile(np.float32(action), (len(obs), 1)))


def stream_from(agent, velocity, boundary, task=TASK):
    core_probe = task.make_batch(1)
    spaces = (core_probe.observation_space, core_probe.action_space)
    controllers = {
        r: SeedGroup(lambda s, a=action: GivenController(constant(a), *spaces, {}, s), [r])
        for r, action in enumerate([(-1.0, 0.0), (1.0, 0.0)])
    }
    stream = SharedStream(
        task,
        controllers,
        task.region_of,
        rewards=lambda r, info, reward: np.asarray(
            task.region_rewards[task.region_order[r]](info), float
        ).copy(),
        boundary_value=boundary,
        n_envs=1,
        seeds=[0],
    )
    stream.obs = stream.core.place([0], agent, (0.0, 0.0), velocity)
    return stream, controllers


def test_forward_crossing_ends_the_region_episode_with_the_boundary_value():
    stream, _ = stream_from(
        (1.02, 0.3), (-2.0, 0.0), boundary=lambda r, obs, members: np.full(len(obs), 5.0)
    )
    assert TASK.region_of(stream.obs).tolist() == [0]
    batches = stream.collect(1)
    assert TASK.region_of(stream.obs).tolist() == [1]
    # Terminated: the return is exactly r + v_plus, with nothing bootstrapped after it.
    assert batches[0].returns.tolist() == pytest.approx([-0.001 + 5.0])
    assert stream.log.region_episodes[-1][2] == 0  # (member, step, region, ...)


def test_backward_crossing_ends_the_region_episode_with_the_failure_reward():
    stream, _ = stream_from(
        (0.9, 0.3), (2.5, 0.0), boundary=lambda r, obs, members: np.zeros(len(obs))
    )
    assert TASK.region_of(stream.obs).tolist() == [1]
    batches = stream.collect(1)
    assert TASK.region_of(stream.obs).tolist() == [0]
    assert batches[1].returns.tolist() == pytest.approx([-0.001 - 1.0])
    # A task may give backward crossings a reward of their own (the paper only ends the episode).
    lenient = dataclasses.replace(TASK, backward_reward=0.0)
    stream, _ = stream_from(
        (0.9, 0.3), (2.5, 0.0), boundary=lambda r, obs, members: np.zeros(len(obs)), task=lenient
    )
    batches = stream.collect(1)
    assert TASK.region_of(stream.obs).tolist() == [0]
    assert batches[1].returns.tolist() == pytest.approx([-0.001])


def test_staying_in_a_region_bootstraps_from_its_own_value():
    stream, controllers = stream_from(
        (1.2, 0.5), (0.0, 0.0), boundary=lambda r, obs, members: 0.0 * obs[:, 0]
    )
    before = stream.obs.copy()
    batches = stream.collect(1)  # a chunk of one step ends: bootstrapped, not terminated
    batch = batches[0]
    expected = -0.001 + TASK.gamma * controllers[0].member(0).value(stream.obs)[0]
    assert batch.returns[0] == pytest.approx(expected, abs=1e-5)
    assert batch.values[0] == pytest.approx(controllers[0].member(0).value(before)[0], abs=1e-6)


def test_gsde_exploration_is_per_env_resampled_and_matches_the_log_probability():
    core = TASK.make_batch(64)
    obs = core.reset(np.arange(64), list(range(64)))
    sde = {"use_sde": True, "sde_sample_freq": 4, "policy_kwargs": {"log_std_init": -1.6}}
    learner = PPOController(core.observation_space, core.action_space, sde, seed=0)
    envs = np.arange(64)
    steps = [learner.act(obs, envs=envs)[1] for _ in range(4)]
    # The same matrix for 3 steps (same state, same noise), a fresh draw at the 4th ...
    assert np.array_equal(steps[0], steps[2]) and not np.allclose(steps[2], steps[3])
    # ... and one matrix per env: two envs in the same state explore differently.
    twin = learner.act(obs[[0, 0]], envs=np.array([0, 1]))[1]
    assert not np.allclose(twin[0], twin[1])
    # The noise has the spread the stored log probability assumes.
    draws = []
    for _ in range(2000):
        learner._matrices = None
        draws.append(learner.act(obs[:1], envs=np.array([0]))[1][0])
    with th.no_grad():
        std = learner.policy.get_distribution(th.as_tensor(obs[:1])).distribution.stddev
    assert np.std(draws, axis=0) == pytest.approx(std.numpy()[0], rel=0.1)
    deterministic = learner.act(obs, deterministic=True, envs=envs)[1]
    assert np.array_equal(deterministic, learner.act(obs, deterministic=True)[1])


SMALL = Budget(steps=1024, n_envs=4, n_steps=64, checkpoints=2, eval_episodes=8)


def test_nan_in_training_is_reported_by_region():
    rewards = dict(TASK.region_rewards, push=lambda info: np.full(len(info["progress"]), np.nan))
    broken = dataclasses.replace(TASK, region_rewards=rewards)
    with pytest.raises(TrainingDiverged, match="NaN or inf in training of pushbox region 'push'"):
        train(broken, registry.method_class("local")(), (), SMALL, seed=0, progress=False)


def test_vf_chained_trains_backwards_with_a_frozen_push():
    trained = train(TASK, registry.method_class("vf-chained")(), (), SMALL, 0, progress=False)
    assert sorted(trained.controllers) == [0, 1]
    stages = trained.curves.groupby("stage")["region"].unique()
    assert set(stages[0]) == {"move to", "push"} and set(stages[1]) >= {"move to"}
    assert len(trained.probes) == 2


def test_refine_next_fits_the_frozen_push_critic_and_keeps_its_policy():
    vf = registry.method_class("vf-chained")
    frozen = train(TASK, vf(), (), SMALL, 0, progress=False).controllers[1].policy
    refined = train(TASK, vf({"refine_next": True}), (), SMALL, 0, progress=False)
    refined = refined.controllers[1].policy

    def parameters(policy, value: bool):
        return {
            k: v
            for k, v in policy.state_dict().items()
            if k.startswith(("value_net", "mlp_extractor.value_net")) == value
        }

    for key, tensor in parameters(frozen, value=False).items():
        assert th.equal(tensor, parameters(refined, value=False)[key]), key
    changed = [
        not th.equal(tensor, parameters(refined, value=True)[key])
        for key, tensor in parameters(frozen, value=True).items()
    ]
    assert changed and all(changed)


def test_nan_in_a_refined_critic_is_reported(monkeypatch):
    refit = PPOController.train_value

    def poisoned(self, replay):
        refit(self, replay)
        with th.no_grad():
            next(self.policy.value_net.parameters()).fill_(np.nan)

    monkeypatch.setattr(PPOController, "train_value", poisoned)
    vf = registry.method_class("vf-chained")({"refine_next": True})
    # at the refit that broke it (the second stage's first batch), not one batch later
    first = SMALL.n_steps * SMALL.n_envs
    with pytest.raises(TrainingDiverged, match=rf"region 'push' at step {first} \(seed 0\)$"):
        train(TASK, vf, (), SMALL, seed=0, progress=False)


def test_refine_next_needs_v_critics():
    with pytest.raises(SpecError, match="refine_next .* needs algorithm 'ppo'"):
        vf = registry.method_class("vf-chained")({"refine_next": True})
        train(TASK, vf, (), dataclasses.replace(SMALL, sac={"learning_starts": 8}), 0, False, "sac")


def test_smoke_tier_end_to_end_is_deterministic(tmp_path):
    runs = {}
    for name in ("first", "second"):
        out = tmp_path / name
        assert main(["run", "pushbox", "--tier", "smoke", "--out", str(out), "--workers", "2"]) == 0
        runs[name] = complete_runs(out)
        assert len(runs[name]) == 5
    assert check.rule_gaps(tmp_path / "first") == []  # every method's boundary rule paid
    by_name = {
        read_manifest(r)["config"]["method"] + str(read_manifest(r)["config"]["given"]): r
        for r in runs["first"]
    }
    assert not pd.read_parquet(by_name["vf-chained[]"] / "episodes.parquet").equals(
        pd.read_parquet(by_name["local[]"] / "episodes.parquet")
    )
    for a, b in zip(runs["first"], runs["second"], strict=True):
        pd.testing.assert_frame_equal(
            pd.read_parquet(a / "episodes.parquet"), pd.read_parquet(b / "episodes.parquet")
        )
    assert main(["report", str(tmp_path / "first")]) == 0
    report = (tmp_path / "first" / "report.md").read_text()
    assert "pi_D Move To (VF) + Push (Manual)" in report and "VF distance to single" in report
    # Every configuration trained on the same total (vf-chained's stages share it), recorded
    # in the manifest per region; the report's contrasts find the pairs pushbox declares.
    totals = set()
    for run in runs["first"]:
        steps = json.loads((run / "manifest.json").read_text())["env_steps"]
        assert steps["total"] == sum(v for k, v in steps.items() if k != "total")
        totals.add(steps["total"])
    assert totals == {2 * 2048}
    for pair in (
        r"| pi_C Move To (VF) + Push (RL) \[refine_next=True\] | pi_A Move To (Local) + Push",
        r"| pi_D Move To (VF) + Push (Manual) \[refine_next=True\] | pi_B Move To (Local) + Push",
        r"| pi_C Move To (VF) + Push (RL) \[refine_next=True\] | pi_E Single |",
    ):
        assert pair in report
    assert "unequal" not in report
    for figure in ("pushbox_training.png", "pushbox_success.png", "pushbox_vf_distance.png"):
        assert (tmp_path / "first" / "figures" / figure).exists()


def test_a_learner_leaves_no_log_folder_behind(tmp_path, monkeypatch):
    # SB3's configure(None, ...) makes tempdir/SB3-<time> per call: one per learner of a sweep.
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    core = TASK.make_batch(2)
    PPOController(core.observation_space, core.action_space, {}, seed=0)
    assert not list(tmp_path.glob("SB3-*"))


@pytest.mark.parametrize(
    "name",
    ["metaworld-push", "metaworld-pick-place", "pushbox-v1", "pushbox-gates", "pointmaze:rooms"],
)
def test_a_batched_core_is_freed_by_reference_counting(name):
    """A core dropped is freed at once, without the cyclic collector: an evaluation builds one
    core per seed, and a Meta-World core of 32 envs left for the collector held about 650 MB
    (a worker was killed for memory after 10 seeds). The envs must be no reference cycle."""
    core = registry.task(name).make_batch(2)
    core.reset(np.arange(2), [0, 1])
    core.step(np.zeros((2, *core.action_space.shape), dtype=np.float32))
    refs = [
        weakref.ref(e)
        for env in getattr(core, "envs", [core])
        for e in (env, getattr(env, "raw", env))
    ]
    gc.disable()
    try:
        del core
        assert [ref() for ref in refs] == [None] * len(refs)
    finally:
        gc.enable()
