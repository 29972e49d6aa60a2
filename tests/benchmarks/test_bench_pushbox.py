"""Push-box performance (opt-in): python -m pytest tests/benchmarks -m benchmark
--benchmark-enable -s [--benchmark-json bench.json]. Each test prints its figure."""

import time

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from btbench import registry
from btbench.sb3.evaluate import ComposedPolicy, evaluate
from btbench.sb3.learners import GivenController
from btbench.tasks.pushbox import ENV_ID
from btbench.tasks.pushbox.batch import PushBoxBatch
from btbench.tasks.pushbox.env import CONFIG

pytestmark = pytest.mark.benchmark
STEPS = 20_000


def _raw_rate(model, data) -> float:
    """Control steps per second of a plain mj_step loop doing the same physics steps."""
    t0 = time.perf_counter()
    for _ in range(STEPS):
        mujoco.mj_step(model, data, nstep=CONFIG.frame_skip)
    return STEPS / (time.perf_counter() - t0)


def _env_rate(n: int) -> float:
    batch = PushBoxBatch(n)
    batch.reset(np.arange(n), list(range(n)))
    actions = np.random.default_rng(0).uniform(-1, 1, (n, 2)).astype(np.float32)
    rounds = max(STEPS // n, 20)
    t0 = time.perf_counter()
    for _ in range(rounds):
        _, _, terminated, truncated, _ = batch.step(actions)
        done = np.flatnonzero(terminated | truncated)
        if done.size:
            batch.reset(done)
    return rounds * n / (time.perf_counter() - t0)


def test_env_steps_per_second_vs_raw_mj_step(benchmark):
    env = gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (STEPS, 2)).astype(np.float32)

    def single() -> float:
        t0 = time.perf_counter()
        for a in actions:
            if any(env.step(a)[2:4]):
                env.reset()
        return STEPS / (time.perf_counter() - t0)

    raw = _raw_rate(env.model, env.data)
    rates = {"raw mj_step": raw, "single gym env": single()}
    for n in (16, 64, 256):
        rates[f"batched x{n}"] = _env_rate(n)
    benchmark.pedantic(lambda: _env_rate(256), rounds=3, iterations=1)
    for name, rate in rates.items():
        benchmark.extra_info[name] = rate
        print(f"{name:>16}: {rate:9.0f} control steps/s ({rate / raw:.0%} of raw)")
    assert rates["batched x256"] > 0


def _policy():
    """Manual push in both regions (a critic network still runs every step)."""
    task = registry.task("pushbox")
    probe = task.make_batch(1)
    spaces = (probe.observation_space, probe.action_space)
    manual = task.given_controllers["push-manual"]
    controllers = {r: GivenController(manual, *spaces, {}, r) for r in (0, 1)}
    return task, ComposedPolicy(controllers, task.region_of)


@pytest.mark.parametrize("episodes", [10_000])
def test_evaluator_vs_sb3_evaluate_policy(benchmark, episodes):
    task, policy = _policy()
    seed = 1_000_000
    t0 = time.perf_counter()
    ours = benchmark.pedantic(
        lambda: evaluate(task.make_batch, policy, episodes, seed), rounds=1, iterations=1
    )
    ours_seconds = time.perf_counter() - t0
    env = DummyVecEnv([lambda: gym.make(ENV_ID)])
    rewards, lengths = [], []
    t0 = time.perf_counter()
    for k in range(episodes):
        env.seed(seed + k)
        r, n = evaluate_policy(policy, env, n_eval_episodes=1, return_episode_rewards=True)
        rewards += r
        lengths += n
    sb3_seconds = time.perf_counter() - t0
    same = np.isclose(ours["accumulated_reward"], rewards, rtol=0, atol=1e-5) & (
        ours["length"].to_numpy() == np.array(lengths)
    )
    speedup = sb3_seconds / ours_seconds
    benchmark.extra_info.update(
        {
            "ours_s": ours_seconds,
            "sb3_s": sb3_seconds,
            "speedup": speedup,
            "identical": int(same.sum()),
        }
    )
    print(
        f"{episodes} episodes: batched evaluator {ours_seconds:.1f} s, SB3 evaluate_policy loop "
        f"{sb3_seconds:.1f} s, {speedup:.1f}x; identical episodes {same.sum()}/{episodes}"
    )
    assert same.all()
