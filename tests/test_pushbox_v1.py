"""PushBox-v1 (issue 22): gymnasium compliance, starts outside the Push region, a box that
rotates, determinism, and the batched core equal to the env step by step."""

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from btbench import registry
from btbench.errors import PluginError
from btbench.tasks.pushbox import V1_ENV_ID, near_box
from btbench.tasks.pushbox.batch import PushBoxBatch
from btbench.tasks.pushbox.env import distance_to_goal
from btbench.tasks.pushbox.manual import push_manual
from btbench.tasks.pushbox.v1 import V1


def test_env_checker_passes_and_the_box_has_a_yaw_joint():
    env = gym.make(V1_ENV_ID)
    check_env(env.unwrapped, skip_render_check=True)
    raw = env.unwrapped
    assert raw.model.nq == 5 and raw.model.joint("box_yaw").type == 3  # mjJNT_HINGE
    assert env.observation_space.shape == (8,)


def test_no_start_inside_the_push_region_over_10000_resets():
    batch = PushBoxBatch(10_000, V1)
    obs = batch.reset(np.arange(10_000), list(range(10_000)))
    assert not near_box(obs, V1).any()
    gap = np.linalg.norm(batch.qpos[:, 0:2] - batch.qpos[:, 2:4], axis=1)
    assert gap.min() >= V1.start_gap > V1.push_distance
    # ... and the box never starts in its goal, every goal is a rectangle shorter than an edge.
    assert (distance_to_goal(batch.qpos[:, 2:4], batch.goal) > 0).all()
    extent = np.maximum(batch.goal[:, 2] - batch.goal[:, 0], batch.goal[:, 3] - batch.goal[:, 1])
    assert np.allclose(extent, V1.goal_width) and V1.goal_width < 2 * V1.half_size
    assert len(np.unique(np.round(batch.goal, 6), axis=0)) > 1_000  # at random places
    # The env's own reset, seed by seed, starts the same 10,000 episodes.
    env = gym.make(V1_ENV_ID).unwrapped
    assert np.array_equal(np.stack([env.reset(seed=s)[0] for s in range(10_000)]), obs)


def test_an_off_centre_push_turns_the_box():
    batch = PushBoxBatch(2, V1)
    batch.reset(np.arange(2), [0, 1])
    # The agent 0.5 m left of the box, level with its centre (slot 0) or 0.15 m above (slot 1),
    # pushed to the right at full force.
    batch.place(np.arange(2), np.array([[-0.5, 0.0], [-0.5, 0.15]]), np.zeros((2, 2)))
    for _ in range(40):
        batch.step(np.array([[1.0, 0.0], [1.0, 0.0]], dtype=np.float32))
    yaw = batch.qpos[:, 4]
    assert abs(yaw[0]) < 1e-6  # a centred push moves it straight
    assert abs(yaw[1]) > 0.1  # one off its centre turns it
    assert (batch.qpos[:, 2] > 0.2).all()  # both boxes moved


@pytest.mark.parametrize("seed", [21, 3, 1009])
def test_same_seed_same_episode_on_the_env_and_the_batched_path(seed):
    env_a, env_b = gym.make(V1_ENV_ID).unwrapped, gym.make(V1_ENV_ID).unwrapped
    batch = registry.task("pushbox-v1").make_batch(2)
    obs_a, _ = env_a.reset(seed=seed)
    obs_b, _ = env_b.reset(seed=seed)
    obs_batch = batch.reset(np.arange(2), [seed, seed + 1])
    assert np.array_equal(obs_a, obs_b) and np.array_equal(obs_a, obs_batch[0])
    rng = np.random.default_rng(seed)
    for _ in range(300):
        # The manual push: contacts with the box and its rotation happen in this episode.
        action = push_manual(obs_a[None], V1)[0] + rng.normal(0.0, 0.2, 2).astype(np.float32)
        a, b = env_a.step(action), env_b.step(action)
        c = batch.step(np.stack([action, action]))
        assert np.array_equal(a[0], b[0]) and a[1] == b[1]
        assert np.array_equal(a[0], c[0][0]) and a[1] == c[1][0] and a[2] == c[2][0]
        assert np.array_equal(env_a.data.qpos, batch.qpos[0])
        obs_a = a[0]
        if a[2] or a[3]:
            break
    assert abs(env_a.data.qpos[4]) > 0.0  # the box turned on the way


def test_the_move_to_and_manual_push_succeed_in_about_the_papers_episode_length():
    # A straight full-force Move To, then the manual push: most succeed, in about as many of the
    # paper's 50 Hz steps as its successes (204-248 on average): 5 to a 10 Hz decision.
    n = 200
    core = registry.task("pushbox-v1").make_batch(n)
    obs = core.reset(np.arange(n), list(range(n)))
    ended = np.zeros(n, dtype=bool)
    lengths, successes = [], 0
    for _ in range(V1.time_limit):
        action = push_manual(obs, V1)
        far = ~near_box(obs, V1)
        heading = obs[:, 6:8] / np.maximum(np.linalg.norm(obs[:, 6:8], axis=1, keepdims=True), 1e-9)
        action[far] = heading[far]
        obs, _, terminated, truncated, info = core.step(action)
        for i in np.flatnonzero((terminated | truncated) & ~ended):
            ended[i] = True
            if info["is_success"][i]:
                successes += 1
                lengths.append(core.steps[i])
        if ended.all():
            break
    assert successes > 0.7 * n
    assert V1.paper_steps_per_step == 5
    assert 150 < np.median(lengths) * V1.paper_steps_per_step < 300


def test_a_stage_in_which_no_region_episode_ends_still_gives_numeric_curves():
    # vf-chained's second stage here is one chunk of 4 x 64 steps: no Move To episode of
    # several hundred steps ends in it. Its curves must still concatenate as numbers (the
    # report refuses a `step` column of objects).
    from btbench.sb3.budget import Budget
    from btbench.sb3.train import train

    budget = Budget.from_dict({"steps": 384, "n_envs": 4, "n_steps": 64, "checkpoints": 1})
    vf = registry.method_class("vf-chained")()
    trained = train(registry.task("pushbox-v1"), vf, (), budget, seed=0, progress=False)
    for table in (trained.curves, trained.episodes):
        assert all(str(table[c].dtype) == "int64" for c in ("step", "stage", "length"))


def test_a_trial_task_changes_the_named_settings_on_the_batch_the_env_and_the_bt():
    task = registry.task("pushbox-v1-trial:box_side=0.4,start_gap=1.1,yaw_damping=0.5")
    assert "box_side=0.4" in task.description and task.name.startswith("pushbox-v1-trial:")
    config = task.env_kwargs["config"]
    assert (config.box_side, config.start_gap, config.yaw_damping) == (0.4, 1.1, 0.5)
    assert config.goal_width == V1.goal_width  # the rest as V1
    env = gym.make(task.env_id, **task.env_kwargs).unwrapped
    assert env.config == config
    batch = task.make_batch(2_000)
    obs = batch.reset(np.arange(2_000), list(range(2_000)))
    gap = np.linalg.norm(batch.qpos[:, 0:2] - batch.qpos[:, 2:4], axis=1)
    assert gap.min() >= 1.1 and not near_box(obs, config).any()
    # The Push region is 2.5 box sides (1 m here, V1's 1.5 m): 1.2 m from the box is outside
    # it here and inside V1's.
    beside = obs.copy()
    beside[:, 6:8] = 1.2 / (2 * config.half_size) * np.array([1.0, 0.0])
    assert not near_box(beside[:1], config).any() and near_box(beside[:1], V1).all()
    assert registry.task("pushbox-v1").env_kwargs == {}
    lenient = registry.task("pushbox-v1-trial:backward_reward=0")
    assert lenient.backward_value == 0.0 and lenient.failure_reward == -1.0
    assert registry.task("pushbox-v1").backward_value == -1.0
    longer = registry.task("pushbox-v1-trial:gamma=0.998,time_limit=300")
    assert longer.gamma == 0.998 and longer.env_kwargs["config"].time_limit == 300
    assert "discount 0.998" in longer.description and registry.task("pushbox-v1").gamma == 0.99


def test_a_bad_trial_setting_is_one_line_naming_it():
    cases = {
        "foo=1": "'foo=1' is not name=value",
        "yaw_damping=fast": "yaw_damping='fast': not a float",
        "box_rotates=maybe": "not a bool",
        "half_size=nan": "not finite",
        "box_side=0.8": "agents would start inside it",
        "backward_reward=never": "backward_reward='never': not a float",
        "gamma=1": "the discount must lie in (0, 1)",
        "gamma=soon": "gamma='soon': not a float",
    }
    for variant, message in cases.items():
        with pytest.raises(PluginError, match=re.escape(message)):
            registry.task(f"pushbox-v1-trial:{variant}")


def test_the_step_cost_is_the_papers_per_second_on_the_env_the_batch_and_the_regions():
    # Table I's -0.001 for each of the paper's 50 Hz steps: five of them in a 10 Hz decision.
    assert V1.paper_steps_per_step == 5 and V1.step_cost == pytest.approx(-0.005)
    env = gym.make(V1_ENV_ID).unwrapped
    env.reset(seed=3)
    _, reward, *_ = env.step(np.zeros(2, dtype=np.float32))  # at rest: the box does not move
    batch = PushBoxBatch(1, V1)
    batch.reset(np.arange(1), [3])
    _, batch_reward, *_ = batch.step(np.zeros((1, 2), dtype=np.float32))
    assert reward == pytest.approx(-0.005) and batch_reward[0] == pytest.approx(-0.005)
    task = registry.task("pushbox-v1")
    info = {"progress": np.array([0.25])}
    assert task.region_rewards["move to"](info)[0] == pytest.approx(-0.005)
    assert task.region_rewards["push"](info)[0] == pytest.approx(0.245)
    assert registry.task("pushbox").region_rewards["move to"](info)[0] == pytest.approx(-0.001)


def test_leaving_the_plane_fails_and_the_goal_area_succeeds_with_table_1s_rewards():
    """Agent off the plane, box off the plane, box in the goal rectangle: failure, failure,
    success, each ending the episode with Table I's -1 / +1 on top of the step cost."""
    batch = PushBoxBatch(3, V1)
    batch.reset(np.arange(3), [0, 1, 2])
    goal = batch.goal
    centre = np.column_stack([goal[:, [0, 2]].mean(1), goal[:, [1, 3]].mean(1)])
    off = V1.half_size + 0.05
    box = np.array([[0.0, 0.0], [off, 0.0], centre[2]])
    agent = np.array([[off, 0.0], [0.0, 0.0], centre[2] - np.sign(centre[2])])  # clear of it
    batch.place(np.arange(3), agent, box)
    _, reward, terminated, _, info = batch.step(np.zeros((3, 2), dtype=np.float32))
    assert terminated.all()
    assert info["failure"].tolist() == [True, True, False]
    assert info["is_success"].tolist() == [False, False, True]
    expected = V1.step_cost + info["progress"] + np.array([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(reward, expected)
