"""Steady-state training rate of a seed group: Local (SAC) on pushbox at the pushbox-sac nightly
learner settings (n_envs 8, n_steps 64, learning_starts 5000, utd 0.5, batch 256), one thread.
The rate is env steps per CPU second over the difference of two run lengths, so the warm-up
(no updates before learning_starts) and the set-up cancel out.

    python results/calibration/seed_batch_rate.py SEEDS [SHORT,LONG]   (default 8192,12288)
        [--task TASK] [--sac JSON]   (default pushbox and the settings above; JSON is laid
                                      over them, e.g. '{"utd": 1.0, "policy_kwargs":
                                      {"net_arch": [256, 256]}}' for metaworld's paper tier)

prints each run's (wall, CPU) seconds and a JSON line with `env_steps_per_cpu_s` (all seeds
together). Measured 2026-12-16 (issue 20), quiet machine: 1 seed 204, 10 seeds 578 env steps
per CPU second (10 seeds take 3.5x one seed); after the fused Adam, the flat minibatch gather
and the first layer's bias folded into its matrix product (issue 21's session): 1 seed 339,
10 seeds 768 (10 seeds take 4.4x one seed: the one-seed update gained more).
"""

import argparse
import json
import time

import torch as th

from btbench import registry
from btbench.sb3.budget import Budget
from btbench.sb3.train import train_group


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("seeds", type=int)
    parser.add_argument("lengths", nargs="?", default="8192,12288")
    parser.add_argument("--task", default="pushbox")
    parser.add_argument("--sac", type=json.loads, default={})
    args = parser.parse_args()
    th.set_num_threads(1)
    k = args.seeds
    short, long = (int(x) for x in args.lengths.split(","))
    task = registry.task(args.task)
    method = registry.method_class("local")()
    task.probe_observations()  # cached once per process: not in the first run's time
    runs = {}
    for steps in (short, long):
        raw = {
            "steps": steps,
            "n_envs": 8,
            "n_steps": 64,
            "checkpoints": 1,
            "sac": {"learning_starts": 5000, "utd": 0.5, "batch_size": 256} | args.sac,
        }
        t0, cpu0 = time.perf_counter(), time.process_time()
        train_group(task, method, (), Budget.from_dict(raw), list(range(k)), False, "sac")
        runs[steps] = (time.perf_counter() - t0, time.process_time() - cpu0)
        print(k, steps, runs[steps], flush=True)
    rate = k * task.n_regions * (long - short) / (runs[long][1] - runs[short][1])
    print(json.dumps({"task": args.task, "seeds": k, "runs": runs, "env_steps_per_cpu_s": rate}))


if __name__ == "__main__":
    main()
