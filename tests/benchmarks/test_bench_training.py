"""Training throughput on push-box, PPO and SAC in one run (opt-in): python -m pytest
tests/benchmarks/test_bench_training.py -m benchmark --benchmark-enable -s. Prints env steps per
second of `local` training (shared stream, both regions learning, one value probe at the end)
at the nightly tiers' settings of the `pushbox` (PPO) and `pushbox-sac` (SAC) suites. The cost
of one SAC gradient step against SB3's `SAC.train`, per seed of a stacked group, is in
test_bench_seed_batch.py."""

import time

import pytest
import torch as th

from btbench import registry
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
