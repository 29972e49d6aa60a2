"""The push-box scene: gymnasium compliance, determinism, rewards (Table I), the manual push."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from btbench import registry
from btbench.tasks.pushbox import ENV_ID, near_box, probe_observations
from btbench.tasks.pushbox.batch import PushBoxBatch
from btbench.tasks.pushbox.env import (
    BOX,
    CONFIG,
    STEP_COST,
    distance_to_goal,
    goal_rectangles,
    outcome,
)
from btbench.tasks.pushbox.manual import push_manual


def test_gymnasium_env_checker_passes_and_mujoco_attributes_are_exposed():
    env = gym.make(ENV_ID)
    check_env(env.unwrapped, skip_render_check=True)
    raw = env.unwrapped
    assert raw.frame_skip == CONFIG.frame_skip
    assert raw.model.nq == 4 and raw.data.qpos.shape == (4,)


def test_same_seed_same_episode_on_the_env_and_the_batched_path():
    env_a, env_b = gym.make(ENV_ID).unwrapped, gym.make(ENV_ID).unwrapped
    batch = PushBoxBatch(2)
    obs_a, _ = env_a.reset(seed=11)
    obs_b, _ = env_b.reset(seed=11)
    obs_batch = batch.reset(np.arange(2), [11, 12])
    assert np.array_equal(obs_a, obs_b) and np.array_equal(obs_a, obs_batch[0])
    rng = np.random.default_rng(0)
    for _ in range(120):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        a = env_a.step(action)
        b = env_b.step(action)
        c = batch.step(np.stack([action, action]))
        assert np.array_equal(a[0], b[0]) and a[1] == b[1]
        assert np.array_equal(a[0], c[0][0]) and a[1] == c[1][0] and a[2] == c[2][0]
        if a[2] or a[3]:
            break


def test_observation_is_scaled_to_the_unit_box():
    obs = probe_observations()
    assert obs.shape == (100 * 625, 8) and np.abs(obs).max() <= 1.0
    assert np.allclose(obs[:, 2:4], 0.0)  # agent at rest


def _state(agent, box):
    return np.array([[*agent, *box]], dtype=float)


def test_reward_table_step_progress_success_failure():
    goal = goal_rectangles(np.array([0]), np.array([0.0]), CONFIG)  # strip along +x
    start = distance_to_goal(np.array([[0.0, 0.0]]), goal)
    # The box moved 0.3 m towards the goal: Delta_dist = 0.3 / d_start on top of the step cost.
    moved, d = outcome(_state((-1, 0), (0.3, 0)), start, start, goal, CONFIG)
    assert moved.progress[0] == pytest.approx(0.3 / start[0])
    assert moved.reward[0] == pytest.approx(STEP_COST + 0.3 / start[0])
    assert not moved.success[0] and not moved.failure[0]
    inside = goal[0, 0] + 0.1
    done, _ = outcome(_state((0, 0), (inside, 0)), d, start, goal, CONFIG)
    assert done.success[0] and done.reward[0] == pytest.approx(STEP_COST + done.progress[0] + 1.0)
    out, _ = outcome(_state((CONFIG.half_size + 0.01, 0), (0, 0)), start, start, goal, CONFIG)
    assert out.failure[0] and out.reward[0] == pytest.approx(STEP_COST - 1.0)


def test_region_rewards_follow_table_1():
    task = registry.task("pushbox")
    info = {"progress": np.array([0.25]), "is_success": np.array([False]), "failure": [False]}
    assert task.region_rewards["move to"](info)[0] == STEP_COST
    assert task.region_rewards["push"](info)[0] == pytest.approx(STEP_COST + 0.25)
    assert (task.local_completion_reward, task.success_reward, task.failure_reward) == (1, 1, -1)


def test_push_region_is_within_two_and_a_half_box_sides():
    batch = PushBoxBatch(2)
    batch.reset(np.arange(2), [0, 1])
    obs = batch.place(np.arange(2), np.array([[0.99, 0.0], [1.01, 0.0]]), np.zeros((2, 2)))
    assert near_box(obs).tolist() == [True, False]
    assert registry.task("pushbox").region_of(obs).tolist() == [1, 0]


def test_manual_push_succeeds_from_easy_starts():
    n = 40
    batch = PushBoxBatch(n)
    batch.reset(np.arange(n), list(range(n)))
    # Easy: the agent at rest right behind the box, on the line from the goal through the box.
    goal_centre = np.column_stack([batch.goal[:, [0, 2]].mean(1), batch.goal[:, [1, 3]].mean(1)])
    box = batch.qpos[:, BOX].copy()
    away = (box - goal_centre) / np.linalg.norm(box - goal_centre, axis=1, keepdims=True)
    obs = batch.place(np.arange(n), box + away * 0.5, box)
    finished = np.zeros(n, bool)
    success = np.zeros(n, bool)
    for _ in range(CONFIG.time_limit):
        obs, _, terminated, truncated, info = batch.step(push_manual(obs))
        success |= info["is_success"] & ~finished
        finished |= terminated | truncated
        if finished.all():
            break
    assert success.mean() >= 0.9


def test_batch_vec_env_resets_like_sb3_vec_envs():
    from btbench.sb3.vec_env import BatchVecEnv

    venv = BatchVecEnv(PushBoxBatch(4), seed=3)
    first = venv.reset()
    assert np.array_equal(first, BatchVecEnv(PushBoxBatch(4), seed=3).reset())
    zeros = np.zeros((4, 2), dtype=np.float32)
    for _ in range(CONFIG.time_limit):
        obs, _, dones, infos = venv.step(zeros)
        if dones.any():
            break
    assert dones.all()  # an agent at rest never finishes: every slot times out together
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert all("terminal_observation" in info for info in infos)
    assert not np.array_equal(obs, np.stack([i["terminal_observation"] for i in infos]))
