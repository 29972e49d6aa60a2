"""The share of the adapter's time spent outside the raw metaworld env, on push-v3.

    python results/calibration/metaworld_adapter_share.py [--rounds N]

The benchmark (tests/benchmarks/test_bench_metaworld.py) compares steps/s of separate passes,
which a VM whose speed drifts between passes makes noisy. This times, within one pass, the
calls into the raw env (step and reset) and prints the rest of the pass's time: the adapter's
own code (MetaWorldEnv, and MetaWorldBatch x8 as the training stream uses it), which no drift
biases. A raw step that is slower inside the batch (8 models in memory, not 1) is not in it;
a second line gives that: raw envs alone, 1 against 8 stepped in turn, paired rounds.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests" / "benchmarks"))

import numpy as np  # noqa: E402
import test_bench_metaworld as bench  # noqa: E402

from btbench.tasks.metaworld import env as metaworld_env  # noqa: E402
from btbench.tasks.metaworld.env import CONFIG, _make_raw  # noqa: E402

inside = [0.0]  # seconds spent in the raw env's step and reset


def _timed(call):
    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        result = call(*args, **kwargs)
        inside[0] += time.perf_counter() - t0
        return result

    return timed


def _raw_rate(actions: np.ndarray, n: int) -> float:
    """Raw envs only: `n` of them stepped in turn, all reset every 200 steps of each."""
    envs = [_make_raw(bench.ENV) for _ in range(n)]
    for env in envs:
        env.reset()
    t0 = time.perf_counter()
    for k, action in enumerate(actions):
        envs[k % n].step(action)
        if (k + 1) % (n * CONFIG.time_limit) == 0:
            for env in envs:
                env.reset()
    return len(actions) / (time.perf_counter() - t0)


class TimedMetaWorldEnv(metaworld_env.MetaWorldEnv):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.raw.step, self.raw.reset = _timed(self.raw.step), _timed(self.raw.reset)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    metaworld_env.MetaWorldEnv = bench.MetaWorldEnv = TimedMetaWorldEnv  # the batch builds these
    actions = bench._actions(bench.STEPS)
    for name, rate in (("MetaWorldEnv", bench._env_rate), ("MetaWorldBatch x8", bench._batch_rate)):
        shares = []
        for _ in range(args.rounds):
            inside[0] = 0.0
            seconds = len(actions) / rate(actions)
            shares.append(100 * (1 - inside[0] / seconds))
        listed = ", ".join(f"{share:.1f}%" for share in shares)
        print(f"{name:>18}: {listed} of the time outside the raw env ({bench.STEPS} steps a pass)")
    one, eight = [], []
    for k in range(2 * args.rounds + 1):  # alternating order
        for n, rates in ((1, one), (8, eight))[:: 1 if k % 2 == 0 else -1]:
            rates.append(_raw_rate(actions, n))
    slowdown = 100 * np.median(1 - np.array(eight) / np.array(one))
    print(f"raw env x8 in turn against x1: {slowdown:+.1f}% (median of the rounds' ratios)")


if __name__ == "__main__":
    main()
