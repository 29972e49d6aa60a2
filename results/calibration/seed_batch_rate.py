"""Steady-state training rate of a seed group: Local (SAC) on pushbox at the pushbox-sac nightly
learner settings (n_envs 8, n_steps 64, learning_starts 5000, utd 0.5, batch 256), one thread.
The rate is env steps per CPU second over the difference of two run lengths, so the warm-up
(no updates before learning_starts) and the set-up cancel out.

    python results/calibration/seed_batch_rate.py SEEDS [SHORT,LONG]   (default 8192,12288)

prints each run's (wall, CPU) seconds and a JSON line with `env_steps_per_cpu_s` (all seeds
together). Measured 2026-12-16 (issue 20), quiet machine: 1 seed 204, 10 seeds 578 env steps
per CPU second (10 seeds take 3.5x one seed); after the fused Adam, the flat minibatch gather
and the first layer's bias folded into its matrix product (issue 21's session): 1 seed 339,
10 seeds 768 (10 seeds take 4.4x one seed: the one-seed update gained more).
"""

import json
import sys
import time

import torch as th

from btbench import registry
from btbench.sb3.budget import Budget
from btbench.sb3.train import train_group


def main() -> None:
    th.set_num_threads(1)
    k = int(sys.argv[1])
    short, long = (int(x) for x in (sys.argv[2] if len(sys.argv) > 2 else "8192,12288").split(","))
    task = registry.task("pushbox")
    method = registry.method_class("local")()
    task.probe_observations()  # cached once per process: not in the first run's time
    runs = {}
    for steps in (short, long):
        raw = {
            "steps": steps,
            "n_envs": 8,
            "n_steps": 64,
            "checkpoints": 1,
            "sac": {"learning_starts": 5000, "utd": 0.5, "batch_size": 256},
        }
        t0, cpu0 = time.perf_counter(), time.process_time()
        train_group(task, method, (), Budget.from_dict(raw), list(range(k)), False, "sac")
        runs[steps] = (time.perf_counter() - t0, time.process_time() - cpu0)
        print(k, steps, runs[steps], flush=True)
    rate = k * task.n_regions * (long - short) / (runs[long][1] - runs[short][1])
    print(json.dumps({"seeds": k, "runs": runs, "env_steps_per_cpu_s": rate}))


if __name__ == "__main__":
    main()
