"""Meta-World throughput (opt-in): python -m pytest tests/benchmarks/test_bench_metaworld.py
-m benchmark --benchmark-enable -s. Prints, in one run, raw metaworld env steps/s against the
adapter's (MetaWorldEnv, and MetaWorldBatch as the training stream uses it) on the same actions
and episode lengths (7 rounds, each timing all three paths in a rotated order: the best rate
of each, and the overhead as the median over rounds of each round's own ratio to raw, which a
drift of the machine's speed between rounds does not bias), and the training throughput at the
`metaworld` suite's nightly settings. The raw env keeps metaworld's own gripper-contact check;
the adapter's faster one (btbench.tasks.metaworld.env.touching_object) makes its overhead
negative."""

import time

import numpy as np
import pytest
import torch as th

from btbench import registry, suite
from btbench.sb3.train import Budget, train
from btbench.tasks.metaworld.env import CONFIG, MetaWorldBatch, MetaWorldEnv, _make_raw

pytestmark = pytest.mark.benchmark

ENV = "push-v3"
STEPS = 4_000
BATCH = 8
ROUNDS = 7


def _actions(n: int) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, (n, 4)).astype(np.float32)


def _raw_rate(actions: np.ndarray) -> float:
    env = _make_raw(ENV)
    env.reset()
    t0 = time.perf_counter()
    for k, action in enumerate(actions):
        env.step(action)
        if (k + 1) % CONFIG.time_limit == 0:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def _env_rate(actions: np.ndarray) -> float:
    env = MetaWorldEnv(ENV)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def _batch_rate(actions: np.ndarray) -> float:
    batch = MetaWorldBatch(BATCH, ENV)
    batch.reset(np.arange(BATCH), list(range(BATCH)))
    chunks = actions.reshape(-1, BATCH, 4)
    t0 = time.perf_counter()
    for chunk in chunks:
        _, _, terminated, truncated, _ = batch.step(chunk)
        done = np.flatnonzero(terminated | truncated)
        if done.size:
            batch.reset(done)
    return len(actions) / (time.perf_counter() - t0)


def test_adapter_overhead_against_raw_metaworld(benchmark):
    actions = _actions(STEPS)
    paths = {
        "raw metaworld env": _raw_rate,
        "MetaWorldEnv": _env_rate,
        f"MetaWorldBatch x{BATCH}": _batch_rate,
    }
    names = list(paths)
    rounds = {name: [] for name in names}
    for k in range(ROUNDS):
        turn = k % len(names)
        for name in names[turn:] + names[:turn]:  # rotated: no path always runs first
            rounds[name].append(paths[name](actions))
    raw = np.array(rounds[names[0]])
    for name in names:
        rates = np.array(rounds[name])
        overhead = 100 * np.median(1 - rates / raw)  # paired within each round
        print(
            f"{name:>22}: best {rates.max():6.0f} env steps/s, median {np.median(rates):6.0f}; "
            f"overhead {overhead:+5.1f}% (median of the rounds' ratios)"
        )
        benchmark.extra_info[f"{name} best"] = float(rates.max())
        benchmark.extra_info[f"{name} overhead %"] = float(overhead)
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    assert all(min(r) > 0 for r in rounds.values())


@pytest.mark.parametrize("method", ["local", "single"])
def test_training_throughput_at_the_nightly_settings(benchmark, method):
    """Env steps/s of training on metaworld-push with the nightly tier's learner settings (a
    short run: 12,288 steps, gradient steps from the 1,000th region transition; one torch
    thread, as in a sweep)."""
    nightly = dict(suite.load("metaworld").tiers["nightly"])
    nightly.pop("seeds", None)
    nightly["sac"] = nightly["sac"] | {"learning_starts": 1_000}
    task = registry.task("metaworld-push")
    steps = 12_288
    budget = Budget.from_dict(nightly | {"steps": steps // task.n_regions, "checkpoints": 1})
    before = th.get_num_threads()
    th.set_num_threads(1)  # as the runner sets it for every run
    try:
        t0 = time.perf_counter()
        train(task, registry.method_class(method)(), (), budget, 0, progress=False, algorithm="sac")
        rate = steps / (time.perf_counter() - t0)
    finally:
        th.set_num_threads(before)
    print(f"{method} (SAC, nightly settings): {rate:.0f} env steps/s of training")
    benchmark.extra_info["env_steps_per_second"] = rate
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    assert rate > 0
