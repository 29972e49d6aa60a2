"""pushbox-gates: the pen with two exits, its three regions and the exit-choice record."""

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

from btbench import registry
from btbench.suite import load
from btbench.tasks.pushbox import GATES_ENV_ID
from btbench.tasks.pushbox.gates import (
    BOTTOM,
    GATES,
    TOP,
    GatesBatch,
    better_exit,
    exit_distance,
    in_pen,
)


def test_env_checker_passes_and_the_env_matches_the_batch_step_by_step():
    env = gym.make(GATES_ENV_ID).unwrapped
    check_env(env, skip_render_check=True)
    batch = GatesBatch(1)
    obs, _ = env.reset(seed=5)
    assert np.array_equal(obs, batch.reset(np.arange(1), [5])[0])
    rng = np.random.default_rng(1)
    for _ in range(80):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        a, b = env.step(action), batch.step(action[None])
        assert np.array_equal(a[0], b[0][0]) and a[1] == b[1][0]
        if a[2] or a[3]:
            break


def test_regions_follow_the_pen_then_the_box():
    task = registry.task("pushbox-gates")
    batch = task.make_batch(3)
    batch.reset(np.arange(3), [0, 1, 2])
    box = batch.qpos[:, 2:4].copy()
    agent = np.array([[-1.3, 0.0], [-0.6, 1.5], box[2] + [0.0, -0.6]])
    obs = batch.place(np.arange(3), agent, box)
    assert task.region_of(obs).tolist() == [0, 1, 2]
    assert task.region_order == ("leave pen", "move to", "push")


def test_walls_hold_the_agent_and_the_exit_taken_is_recorded():
    batch = GatesBatch(3)
    batch.reset(np.arange(3), [0, 1, 2])
    box = batch.qpos[:, 2:4].copy()
    gap_x = GATES.pen_right - GATES.exit_width / 2
    agent = np.array([[GATES.pen_left + 0.4, 0.0], [gap_x, 0.5], [gap_x, -0.5]])
    batch.place(np.arange(3), agent, box)
    up = np.array([[0.0, 1.0], [0.0, 1.0], [0.0, -1.0]], dtype=np.float32)
    for _ in range(25):
        batch.step(up)
    assert in_pen(batch.qpos[:1, 0:2])[0]  # under the closed part of the top wall
    assert batch.qpos[0, 1] < GATES.pen_half_height
    assert batch.exit.tolist() == [0, TOP, BOTTOM]
    extras = [batch.episode_extras(i) for i in range(3)]
    assert [e["exit"] for e in extras] == ["none", "top", "bottom"]
    for i in (1, 2):
        assert extras[i]["better_exit"] == (better_exit(batch.goal[i : i + 1])[0] == batch.exit[i])


def test_the_better_exit_is_not_the_nearer_one():
    layouts = GATES.layouts(np.random.default_rng(0), 4000)
    better = better_exit(layouts["goal"])
    exits = GATES.exits()
    nearer_agent = np.where(layouts["agent"][:, 1] > 0, TOP, BOTTOM)
    to_box = np.linalg.norm(layouts["box"][:, None, :] - exits[None], axis=2)
    nearer_box = np.where(to_box[:, 0] < to_box[:, 1], TOP, BOTTOM)
    assert set(np.unique(better)) == {TOP, BOTTOM}
    assert abs(np.mean(better == nearer_agent) - 0.5) < 0.03
    assert abs(np.mean(better == nearer_box) - 0.5) < 0.03
    assert np.abs(to_box[:, 0] - to_box[:, 1]).max() < 2 * GATES.box_y + 1e-9
    assert np.all(exit_distance(exits) == 0.0)
    assert np.all(in_pen(layouts["agent"]))


def test_the_report_run_in_two_parts_is_the_whole_suite():
    """The gates report run runs in two suite files (results/calibration/pushbox-gates-noccp.toml,
    then pushbox-gates-ccp.toml once cooperative-critic was calibrated) into one folder: together
    their nightly cells are the suite's own, so `btbench run pushbox-gates` there redoes nothing."""
    here = Path(__file__).resolve().parents[1] / "results" / "calibration"
    parts = [load(str(here / f"pushbox-gates-{p}.toml")) for p in ("noccp", "ccp")]
    cells = [c.fingerprint for part in parts for c in part.cells("nightly")]
    whole = [c.fingerprint for c in load("pushbox-gates").cells("nightly")]
    assert len(whole) == 60 and sorted(cells) == sorted(whole)
