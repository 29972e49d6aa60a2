"""Meta-World adapters: the 50 v3 tasks, the multi-stage BTs under the scripted experts, and
the quirks the adapter handles (layout seeding, observation bounds, env checkers, rendering)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from metaworld.sawyer_xyz_env import SawyerXYZEnv
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from btbench import check, registry
from btbench.cli import main
from btbench.errors import BtbenchError, PluginError, SpecError
from btbench.report_env import scene
from btbench.sb3.evaluate import ComposedPolicy, evaluate
from btbench.sb3.learners import GivenController
from btbench.storage import complete_runs, read_manifest
from btbench.tasks.metaworld import ENV_ID, held
from btbench.tasks.metaworld.env import (
    ENV_NAMES,
    MetaWorldBatch,
    MetaWorldEnv,
    _make_raw,
    tcp_to_object,
)
from btbench.tasks.metaworld.scripted import DegradedExpert, Expert, expert_episode
from btbench.tasks.metaworld.thresholds import THRESHOLDS, calibrate

MULTI_STAGE = ("metaworld-push", "metaworld-pick-place", "metaworld-drawer-open")


def test_every_v3_env_builds_a_task_that_runs_with_valid_regions():
    assert len(ENV_NAMES) == 50
    rng = np.random.default_rng(0)
    for name in ENV_NAMES:
        task = registry.task(f"metaworld:{name}")
        assert task.region_order == ("reach", "manipulate")
        batch = task.make_batch(1)
        obs = batch.reset(np.arange(1), [0])
        regions = [task.region_of(obs)[0]]
        for _ in range(50):
            obs, reward, terminated, truncated, info = batch.step(
                rng.uniform(-1, 1, (1, 4)).astype(np.float32)
            )
            assert 0.0 <= reward[0] <= 10.0 and np.isfinite(info["progress"][0])
            if terminated[0]:  # success ends the episode; the root stops there
                break
            regions.append(task.region_of(obs)[0])
        assert set(regions) <= {0, 1}, name


def test_unknown_env_name_and_family_are_one_clear_error():
    with pytest.raises(SpecError, match="unknown Meta-World v3 env 'push-v9'"):
        registry.task("metaworld:push-v9")
    with pytest.raises(PluginError, match="unknown task family 'metawrld'"):
        registry.task("metawrld:push-v3")


def _expert_episodes(task_name: str, episodes: int = 20):
    """Regions visited at every step and the success of each episode, the expert acting."""
    task = registry.task(task_name)
    env = MetaWorldEnv(task.env_kwargs["env_name"])
    expert = Expert(task.env_kwargs["env_name"])
    for seed in range(episodes):
        states, success = expert_episode(env, expert, seed)
        yield task.region_of(states[:-1]), success  # the last state ends the episode


@pytest.mark.parametrize("task_name", MULTI_STAGE)
def test_multi_stage_regions_switch_in_order_under_the_expert(task_name):
    n_regions = registry.task(task_name).n_regions
    for regions, success in _expert_episodes(task_name):
        assert success
        assert (np.diff(regions) >= 0).all(), f"backward switch: {regions.tolist()}"
        assert regions[-1] == n_regions - 1  # the last region is reached before success


@pytest.mark.parametrize("task_name", MULTI_STAGE)
def test_the_expert_through_the_bt_keeps_its_success_rate(task_name):
    task = registry.task(task_name)
    episodes = 20
    alone = sum(success for _, success in _expert_episodes(task_name, episodes))
    make = task.make_batch(1)
    spaces = (make.observation_space, make.action_space)
    names = [f"scripted-{r.replace(' ', '-')}" for r in task.region_order]
    controllers = {
        region: GivenController(given, *spaces, {}, seed=0)
        for region, given in task.given(names).items()
    }
    policy = ComposedPolicy(controllers, task.region_of)
    composed = evaluate(task.make_batch, policy, episodes, 0, slots=5)
    assert composed["success"].sum() == alone == episodes


@pytest.mark.parametrize("env_name", ["push-v3", "pick-place-v3", "drawer-open-v3"])
def test_threshold_table_is_what_the_calibration_gives(env_name):
    assert calibrate(env_name) == THRESHOLDS[env_name]


def test_pick_place_holds_only_between_closed_fingers():
    obs = np.zeros((3, 39), dtype=np.float32)
    obs[:, 0:3] = [0.0, 0.6, 0.065]  # tool centre at z = 0.02
    obs[:, 4:7] = [0.0, 0.6, 0.02]
    obs[:, 3] = [0.4, 0.9, 0.4]  # closed, open, closed
    obs[2, 4] = 0.05  # the object 5 cm away
    assert held(obs).tolist() == [True, False, False]


def test_same_seed_same_episode_and_fresh_layouts_per_reset():
    env, expert = MetaWorldEnv("pick-place-v3"), Expert("pick-place-v3")
    batch = MetaWorldBatch(2, "pick-place-v3")
    first, _ = env.reset(seed=7)
    both = batch.reset(np.arange(2), [7, 8])
    assert np.array_equal(first, both[0]) and not np.array_equal(both[0][4:7], both[1][4:7])
    obs = first
    for _ in range(30):
        action = expert(obs[None])
        obs, reward, *_ = env.step(action[0])
        batch_obs, batch_reward, *_ = batch.step(np.repeat(action, 2, axis=0))
        assert np.array_equal(obs, batch_obs[0]) and reward == batch_reward[0]
    layouts = {tuple(env.reset()[0][4:7].round(4)) for _ in range(5)}  # no seed: fresh layouts
    assert len(layouts) == 5


@pytest.mark.parametrize("env_name", ["push-v3", "pick-place-v3"])
def test_the_fast_contact_check_is_metaworlds_bit_for_bit(env_name):
    """The adapter's `touching_object` against metaworld's own along the expert's grasps and
    pushes (noisy on odd seeds): the same answer at every step, both answers met, and the same
    episodes as an env that keeps metaworld's check."""
    env, plain, expert = MetaWorldEnv(env_name), MetaWorldEnv(env_name), Expert(env_name)
    del plain.raw.touching_object  # back to SawyerXYZEnv's method
    noise, answers = np.random.default_rng(0), []
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        assert np.array_equal(obs, plain.reset(seed=seed)[0])
        for _ in range(120):
            object_id = env.raw._get_id_main_object()
            ours = env.raw.touching_object(object_id)
            assert ours == SawyerXYZEnv.touching_object(env.raw, object_id)
            answers.append(ours)
            action = expert(obs[None])[0] + (seed % 2) * noise.normal(0.0, 0.3, 4)
            obs, reward, terminated, truncated, _ = env.step(action)
            plain_obs, plain_reward, *_ = plain.step(action)
            assert np.array_equal(obs, plain_obs) and reward == plain_reward
            if terminated or truncated:
                break
    assert any(answers) and not all(answers)


def test_observation_space_has_goal_bounds_and_contains_every_observation():
    raw = _make_raw("push-v3")
    assert raw.reward_function_version == "v2"
    assert (raw.observation_space.high[36:39] == raw.observation_space.low[36:39]).all()
    env = MetaWorldEnv("push-v3")
    assert (env.observation_space.high[36:39] > env.observation_space.low[36:39]).all()
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        assert env.observation_space.contains(obs)
        obs = env.step(rng.uniform(-1, 1, 4).astype(np.float32))[0]


def test_env_checkers_pass_with_no_goal_env_false_positive():
    env = gym.make(ENV_ID, env_name="push-v3").unwrapped
    check_env(env, skip_render_check=True)
    assert not hasattr(env, "compute_reward")  # what made SB3 take metaworld for a GoalEnv
    sb3_check_env(MetaWorldEnv("push-v3"), warn=False)


def test_episodes_end_on_success_with_the_progress_terms_of_the_region_rewards():
    env, expert = MetaWorldEnv("push-v3"), Expert("push-v3")
    obs, _ = env.reset(seed=1)
    start_distance = tcp_to_object(obs[None])[0]
    progress, reach, terminated, steps = 0.0, 0.0, False, 0
    while not terminated:
        obs, reward, terminated, truncated, info = env.step(expert(obs[None])[0])
        progress += info["progress"]
        reach += info["reach_progress"]
        steps += 1
        assert not truncated
    assert info["is_success"] and steps < env.config.time_limit
    end_distance = tcp_to_object(obs[None])[0]
    assert reach == pytest.approx((start_distance - end_distance) / start_distance)
    start, _ = env.raw.evaluate_state(env.reset(seed=1)[0], np.zeros(4, dtype=np.float32))
    assert progress == pytest.approx((reward - start) / 10.0)


def test_degraded_expert_is_a_deterministic_noisy_expert():
    obs = MetaWorldEnv("push-v3").reset(seed=0)[0][None].repeat(2, axis=0)
    obs[1, 0] += 0.01
    degraded, expert = DegradedExpert("push-v3"), Expert("push-v3")
    assert np.array_equal(degraded(obs), degraded(obs))
    noise = degraded(obs) - np.clip(expert(obs), -1, 1)
    assert np.abs(noise).max() > 0.05 and not np.allclose(noise[0], noise[1])


def test_given_aliases_name_the_last_region():
    task = registry.task("metaworld-pick-place")
    assert task.given_controllers["scripted"].action == "place"
    assert task.given_controllers["degraded-grasp"].action == "grasp"
    with pytest.raises(BtbenchError, match="no given controller 'scripted-lift'"):
        task.given(["scripted-lift"])


def test_scene_picture_is_skipped_with_a_message_when_gl_fails(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    picture, why = scene("metaworld-push", tmp_path / "scene.png")
    assert picture is None and why.startswith("scene picture skipped: offscreen rendering")


@pytest.mark.slow  # about 4 min on 2 cores (24 runs); opt-in since the Ray and seed-batch tests
def test_smoke_tier_of_the_metaworld_suite_end_to_end(tmp_path):
    out = tmp_path / "metaworld"
    assert main(["run", "metaworld", "--tier", "smoke", "--out", str(out), "--workers", "2"]) == 0
    runs = [read_manifest(r)["config"] for r in complete_runs(out)]
    assert len(runs) == 3 * 8
    assert check.rule_gaps(out) == []  # every method's boundary rule paid a crossing
    assert {r["task"] for r in runs} == set(MULTI_STAGE)
    assert {r["algorithm"] for r in runs} == {"sac"}
    assert main(["report", str(out), "--out", str(tmp_path / "report")]) == 0
    report = (tmp_path / "report" / "report.md").read_text()
    for task_name in MULTI_STAGE:
        assert f"## {task_name}" in report
    assert "| VF + Degraded |" in report and "| configuration | success rate %" in report
