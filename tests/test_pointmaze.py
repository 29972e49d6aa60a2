"""The `pointmaze` family (issue 23 item 2): multi-room PointMaze tasks whose regions are rooms."""

import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from btbench import check, registry, report_env
from btbench.cli import main
from btbench.storage import complete_runs
from btbench.tasks.pointmaze.env import (
    LAYOUTS,
    MazeMap,
    PointMazeRoomsEnv,
    goal_position,
    physics_step,
    position,
)

LAYOUT_NAMES = sorted(LAYOUTS)


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_the_env_passes_gymnasiums_checker(name):
    env = gym.make("btbench/PointMazeRooms-v0", layout_name=name)
    check_env(env.unwrapped, skip_render_check=True)


def test_an_unknown_layout_is_one_clear_error():
    with pytest.raises(Exception, match="unknown pointmaze layout 'nope'; one of"):
        registry.task("pointmaze:nope")


def test_building_an_env_leaves_no_maze_file_in_the_temp_folder(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where gymnasium-robotics writes
    env = PointMazeRoomsEnv("rooms")
    assert list(tmp_path.iterdir()) == []
    obs, _ = env.reset(seed=0)  # the loaded model needs the file no more
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    assert np.isfinite(obs).all()
    env.close()


def test_the_lean_physics_step_is_pointenvs_step_bit_for_bit():
    """env.physics_step against gymnasium-robotics' own PointEnv.step, from the same state, on
    actions that drive the ball into walls and over the speed limit."""
    ours, theirs = (PointMazeRoomsEnv("rooms").raw.point_env for _ in range(2))
    for env in (ours, theirs):
        env.reset(seed=3)
    rng = np.random.default_rng(1)
    clipped = touching = 0
    for t in range(2000):
        push = np.sign(np.sin([t / 97.0, t / 61.0]))  # long pushes: fast, and into walls
        action = np.clip(push + rng.normal(0, 0.3, 2), -1.0, 1.0)
        physics_step(ours.model, ours.data, action)
        theirs.step(action)
        clipped += np.abs(theirs.data.qvel).max() > 5.0
        touching += theirs.data.ncon > 1  # the floor, and a wall
        for name in ("qpos", "qvel", "qacc_warmstart", "ctrl", "time"):
            np.testing.assert_array_equal(getattr(ours.data, name), getattr(theirs.data, name))
    assert clipped > 0 and touching > 0  # the speed limit and the walls both came into play


@pytest.mark.parametrize("name", ["rooms", "fig1-mix"])
def test_the_batched_core_is_the_env_step_by_step(name):
    task = registry.task(f"pointmaze:{name}")
    core = task.make_batch(3)
    envs = [PointMazeRoomsEnv(name) for _ in range(3)]
    obs = core.reset(np.arange(3), [5, 6, 7])
    for i, env in enumerate(envs):
        np.testing.assert_array_equal(obs[i], env.reset(seed=5 + i)[0])
    rng = np.random.default_rng(0)
    for _ in range(150):
        actions = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        obs, reward, terminated, truncated, _ = core.step(actions)
        for i, env in enumerate(envs):
            o, r, te, tr, _ = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert (reward[i], terminated[i], truncated[i]) == (r, te, tr)
        done = np.flatnonzero(terminated | truncated)
        core.reset(done)
        for i in done:
            envs[i].reset()
            np.testing.assert_array_equal(core.observe()[i], envs[i]._obs())


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_episodes_start_in_room_1_and_the_regions_are_the_rooms(name):
    task = registry.task(f"pointmaze:{name}")
    core = task.make_batch(300)
    obs = core.reset(np.arange(300), list(range(300)))
    maze = core.envs[0].maze
    assert (maze.room_at(position(obs, maze)) == 1).all()
    assert (task.region_of(obs) == 0).all()
    # A ball just inside each door of room 1 is in the next region.
    doors = maze.exits[1]
    probe = obs[: len(doors)].copy()
    probe[:, :2] = (doors / maze.half_extent).astype(np.float32)
    if name == "fig1-mix":  # the target is drawn on entering room 2: say A was
        a = core.envs[0].config.targets()["A"]
        probe[:, 4:7] = np.append(a / maze.half_extent, 1.0).astype(np.float32)
    assert (task.region_of(probe) == 1).all()


def test_the_mix_draws_its_target_on_entering_room_2_a_with_30_percent():
    env = PointMazeRoomsEnv("fig1-mix")
    maze, drawn = env.maze, []
    door = maze.exits[1][0]
    for seed in range(400):
        obs, _ = env.reset(seed=seed)
        assert obs[6] == 0.0 and (obs[4:6] == 0.0).all()  # unknown in room 1
        raw = env.raw.point_env
        raw.set_state(door - np.array([0.6, 0.0]), np.array([5.0, 0.0]))  # about to enter
        obs, *_ = env.step(np.array([1.0, 0.0]))
        assert obs[6] == 1.0
        a = env.config.targets()["A"]
        drawn.append(np.linalg.norm(goal_position(obs[None], maze)[0] - a) < 0.5)
    share = np.mean(drawn)
    assert 0.23 < share < 0.37  # 0.3 within about 3 standard errors (n = 400)


def test_the_time_limit_is_twice_the_longest_path_at_top_speed():
    maze = MazeMap("#####\n#1#2#\n#122#\n#####")
    assert maze.path_length(maze.cells("1"), np.array([[1, 3]])) == 4  # from (1, 1)
    # Figure 1's map: room 1's farthest cell is 17 cells (metres) from A; at 5 m/s and 20
    # decisions per second a metre takes 4 decisions.
    assert LAYOUTS["fig1-a"].time_limit == 2 * 17 * 4


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_a_waypoint_controller_solves_every_layout_within_the_time_limit(name):
    """Through the nearest door of each room, then to the target: the tasks are solvable."""
    task = registry.task(f"pointmaze:{name}")
    n = 16
    core = task.make_batch(n)
    maze = core.envs[0].maze
    obs = core.reset(np.arange(n), list(range(n)))
    done, success = np.zeros(n, bool), np.zeros(n, bool)
    progress = np.zeros(n)
    region = task.region_of(obs)
    for _ in range(core.envs[0].config.time_limit):
        xy = position(obs, maze)
        room = maze.room_at(xy)
        way = goal_position(obs, maze)
        for k, doors in maze.exits.items():
            pick = room == k
            nearest = np.linalg.norm(xy[pick, None] - doors[None], axis=2).argmin(axis=1)
            way[pick] = doors[nearest] + np.array([0.6, 0.0])  # through the door
        actions = np.clip(2.0 * (way - xy) - 3.0 * obs[:, 2:4], -1, 1).astype(np.float32)
        obs, _, terminated, truncated, info = core.step(actions)
        live = ~done
        name_of = task.region_order
        reward = np.zeros(n)
        for r in np.unique(region[live]):
            pick = live & (region == r)
            reward[pick] = task.region_rewards[name_of[r]](info)[pick]
        progress += reward
        success |= terminated & live
        done |= terminated | truncated
        region = task.region_of(obs)
        if done.all():
            break
    assert success.all()
    assert (progress > 0).all()  # the region rewards pay for moving toward the exits


def test_the_smoke_tier_of_the_pointmaze_suite_end_to_end(tmp_path, monkeypatch):
    out = tmp_path / "pm"
    assert main(["run", "pointmaze", "--tier", "smoke", "--out", str(out), "--workers", "2"]) == 0
    assert len(complete_runs(out)) == 4 * 6
    assert check.rule_gaps(out) == []  # every method's boundary rule paid a crossing
    assert main(["report", str(out)]) == 0
    text = (out / "report.md").read_text()
    for name in LAYOUT_NAMES:
        assert f"## pointmaze:{name}" in text
    # The suite's own contrast (CCP against Local), beside the default rules' VF rows.
    assert "| CCP (SAC) \\[eta=0.75\\] | Local (SAC) | accumulated reward |" in text
    assert "| VF (SAC) | CCP (SAC) \\[eta=0.75\\] | success % |" in text
    # What a reference keeps (results/copy_sweep.py: no raw probes, the per-layout VF distance
    # instead) reports the same tables.
    copy = tmp_path / "copy"
    script = Path(__file__).resolve().parents[1] / "results" / "copy_sweep.py"
    subprocess.run([sys.executable, str(script), str(out), str(copy)], check=True)
    assert not list(copy.rglob("probes.parquet")) and list(copy.rglob("vf_distance.parquet"))
    # One task's runs re-reported (a whole second report would double the test's time), its
    # tables only: the figures and the scene picture (a child process) were drawn above.
    monkeypatch.setattr(report_env, "draw", lambda *args, **kwargs: [])
    monkeypatch.setattr(report_env, "scenes", lambda paths: {t: (None, "") for t in paths})
    one = "pointmaze_fig1-a"
    assert main(["report", str(out / one), "--out", str(tmp_path / "a")]) == 0
    assert main(["report", str(copy / one), "--out", str(tmp_path / "b")]) == 0
    rows = [
        [ln for ln in (tmp_path / k / "report.md").read_text().splitlines() if ln.startswith("| ")]
        for k in "ab"
    ]
    assert rows[0] == rows[1] and len(rows[0]) > 6


@pytest.mark.parametrize("name", ["rooms", "fig1-mix"])
def test_a_pickled_batch_steps_on_bitwise(name):
    """What a training snapshot keeps of the core (btbench.sb3.snapshot): MuJoCo's integration
    state, targets, step counts and random streams; small, and the copy goes on as the original."""
    task = registry.task(f"pointmaze:{name}")
    core = task.make_batch(6)
    core.reset(np.arange(6), list(range(6)))
    rng = np.random.default_rng(0)

    def step(batches, actions):
        out = [b.step(actions) for b in batches]
        done = np.flatnonzero(out[0][2] | out[0][3])
        for b in batches:
            b.reset(done)
        return out

    for _ in range(40):
        step([core], rng.uniform(-1, 1, (6, 2)).astype(np.float32))
    data = cloudpickle.dumps(core)
    assert core.resumable and len(data) < 100_000
    twin = pickle.loads(data)
    for _ in range(200):
        a, b = step([core, twin], rng.uniform(-1, 1, (6, 2)).astype(np.float32))
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        for key in a[4]:
            np.testing.assert_array_equal(a[4][key], b[4][key])
