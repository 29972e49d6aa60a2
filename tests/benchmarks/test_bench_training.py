"""Training throughput on push-box, PPO and SAC in one run (opt-in): python -m pytest
tests/benchmarks/test_bench_training.py -m benchmark --benchmark-enable -s. Prints env steps per
second of `local` training (shared stream, both regions learning, one value probe at the end)
at the nightly tiers' settings of the `pushbox` (PPO) and `pushbox-sac` (SAC) suites, and the
cost of one SAC gradient step: SB3's `SAC.train` (its own optimizers) against the learner's
`SACUpdate` (btbench.sb3.sac), same networks and batch."""

import time

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

from btbench import registry
from btbench.sb3.learners import _SpacesEnv
from btbench.sb3.sac import SAC_DEFAULTS, SACController, _extend
from btbench.sb3.train import Budget, train

pytestmark = pytest.mark.benchmark

PPO_BUDGET = {"n_envs": 16, "n_steps": 256, "ppo": {"policy_kwargs": {"log_std_init": -1.0}}}
SAC_BUDGET = {"n_envs": 8, "n_steps": 64}
CASES = [
    ("ppo", 1, 1.0, 65_536),
    ("sac", 1, 0.25, 16_384),
    ("sac", 2, 0.25, 16_384),
    ("sac", 1, 0.5, 16_384),
    ("sac", 1, 1.0, 8_192),
]


def _rate(algorithm: str, threads: int, utd: float, steps: int) -> float:
    task = registry.task("pushbox")
    method = registry.method_class("local")()
    if algorithm == "ppo":
        raw = PPO_BUDGET
    else:
        raw = SAC_BUDGET | {"sac": {"utd": utd, "learning_starts": 1_000, "value_samples": 8}}
    budget = Budget.from_dict(raw | {"steps": steps // task.n_regions, "checkpoints": 1})
    before = th.get_num_threads()
    th.set_num_threads(threads)
    try:
        t0 = time.perf_counter()
        train(task, method, (), budget, seed=0, progress=False, algorithm=algorithm)
        return steps / (time.perf_counter() - t0)
    finally:
        th.set_num_threads(before)


def test_training_env_steps_per_second_ppo_and_sac(benchmark):
    rates = {}
    for algorithm, threads, utd, steps in CASES:
        name = f"{algorithm} threads={threads}" + (f" utd={utd:g}" if algorithm == "sac" else "")
        rates[name] = _rate(algorithm, threads, utd, steps)
        print(f"{name:>24}: {rates[name]:8.0f} env steps/s of training ({steps} steps)")
    benchmark.extra_info.update(rates)
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    assert all(rate > 0 for rate in rates.values())


def test_sac_gradient_step_sb3_train_against_sac_update(benchmark, random_replay):
    th.set_num_threads(1)
    obs_space = gym.spaces.Box(-1.0, 1.0, (8,), dtype=np.float32)  # push-box's sizes
    act_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    rng = np.random.default_rng(0)
    rows = random_replay(rng, 20_000, obs_dim=8, done_rate=0.01)
    ours = SACController(obs_space, act_space, {}, seed=0)
    stock = SAC(
        "MlpPolicy",
        _SpacesEnv(obs_space, act_space),
        learning_starts=0,
        seed=0,
        device="cpu",
        **SAC_DEFAULTS,
    )
    stock.set_logger(configure(None, [""]))
    for buffer in (ours.buffer, stock.replay_buffer):
        _extend(buffer, rows)
    steps, rounds = 500, 4
    times = {"SAC.train": [], "SACUpdate": []}
    for _ in range(rounds):  # interleaved: both see the same machine load
        t0 = time.process_time()
        stock.train(gradient_steps=steps, batch_size=stock.batch_size)
        times["SAC.train"].append((time.process_time() - t0) / steps)
        t0 = time.process_time()
        ours.update(steps)
        times["SACUpdate"].append((time.process_time() - t0) / steps)
    best = {name: min(values) * 1e3 for name, values in times.items()}
    for name, ms in best.items():
        print(
            f"{name:>10}: {ms:.2f} ms CPU per gradient step (batch 256, 64 x 64, best of {rounds})"
        )
    print(f"   speedup: {best['SAC.train'] / best['SACUpdate']:.2f}x")
    benchmark.extra_info.update(best)
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    assert all(ms > 0 for ms in best.values())
