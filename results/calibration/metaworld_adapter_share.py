"""The share of the adapter's time spent outside the raw metaworld env, on push-v3.

    python results/calibration/metaworld_adapter_share.py [--rounds N]

The benchmark (tests/benchmarks/test_bench_metaworld.py) compares steps/s of separate passes,
which a VM whose speed drifts between passes makes noisy. This times, within one pass, the
calls into the raw env (step and reset) and prints the rest of the pass's time: the adapter's
own code (MetaWorldEnv, and MetaWorldBatch x8 as the training stream uses it), which no drift
biases. A raw step that is slower inside the batch (8 models in memory, not 1) is not in it.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests" / "benchmarks"))

import test_bench_metaworld as bench  # noqa: E402

from btbench.tasks.metaworld import env as metaworld_env  # noqa: E402

inside = [0.0]  # seconds spent in the raw env's step and reset


def _timed(call):
    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        result = call(*args, **kwargs)
        inside[0] += time.perf_counter() - t0
        return result

    return timed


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


if __name__ == "__main__":
    main()
