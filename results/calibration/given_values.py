"""Given controllers' fitted values at hand-over states against their Monte Carlo returns
(issue 22, item 2).

    python results/calibration/given_values.py [--steps N] [--cases pushbox-v1:push-manual ...]

Each case trains one seed of `local` with given controllers in every region (the previous
regions' noisy controllers hand over, the case's given controller's critic is fitted as in any
run), once with the hand-over entries' Monte Carlo returns in the value fit
(GivenController.entry_memory = ENTRY_MEMORY) and once with TD(lambda) on the stream's visits alone
(entry_memory = 0, the fit before issue 22); then rolls out 300 held-out layouts
(btbench.sb3.handover) and prints |V - G| at their hand-over states in units of the returns'
range (btbench.sb3.handover.value_error: as an expectation by deciles of V, its bias, per state,
and its skill over the best constant), beside the fitted value's and the returns' means.
The default budget is the test's (tests/test_given_values.py).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from btbench import registry
from btbench.sb3.handover import handover_returns, value_error
from btbench.sb3.learners import ENTRY_MEMORY, GivenController
from btbench.sb3.train import Budget, train

HELD_OUT = list(range(50_000, 50_300))


CASES = {
    "pushbox-v1:push-manual": ("pushbox-v1", ("noisy-move-to", "push-manual")),
    "pushbox:push-manual": ("pushbox", ("noisy-move-to", "push-manual")),
    "metaworld-push:scripted": ("metaworld-push", ("degraded-reach", "scripted")),
    "metaworld-push:degraded": ("metaworld-push", ("degraded-reach", "degraded")),
    "metaworld-drawer-open:scripted": ("metaworld-drawer-open", ("degraded-reach", "scripted")),
    "metaworld-drawer-open:degraded": ("metaworld-drawer-open", ("degraded-reach", "degraded")),
    "metaworld-pick-place:scripted": (
        "metaworld-pick-place",
        ("degraded-reach", "degraded-grasp", "scripted"),
    ),
    "metaworld-pick-place:degraded": (
        "metaworld-pick-place",
        ("degraded-reach", "degraded-grasp", "degraded"),
    ),
}


def case_task(task_name: str):
    return registry.task(task_name)


def fit(task, given: tuple[str, ...], steps: int, memory: int, n_steps: int, seed: int = 0):
    GivenController.entry_memory = memory
    budget = Budget(steps=steps, n_envs=16, n_steps=n_steps, checkpoints=1, eval_episodes=0)
    trained = train(task, registry.method_class("local")(), given, budget, seed, progress=False)
    return trained.controllers


def check(case: str, steps: int, n_steps: int) -> list[dict]:
    task_name, given = CASES[case]
    task = case_task(task_name)
    region = task.n_regions - 1
    acts = {r: task.given_controllers[g].act for r, g in enumerate(given)}
    entry, returns = handover_returns(task, acts, region, HELD_OUT, task.gamma)
    fits = {"best constant": (np.full(len(returns), returns.mean()), 0.0)}
    for memory in (ENTRY_MEMORY, 0):
        t0 = time.perf_counter()
        controllers = fit(task, given, steps, memory, n_steps)
        values = controllers[region].value(entry)
        fits["TD + entries" if memory else "TD only"] = (values, time.perf_counter() - t0)
    return [
        value_error(values, returns)
        | {"case": case, "fit": name, "V": float(values.mean()), "G": float(returns.mean())}
        | {"seconds": seconds}
        for name, (values, seconds) in fits.items()
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=50_000, help="env steps per region")
    parser.add_argument("--n-steps", type=int, default=8, help="stream steps per update")
    parser.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    args = parser.parse_args()
    torch.set_num_threads(1)  # as in a sweep: small ops on oversubscribed threads are slow
    print(
        "| case | fit | entries | G range | calibration | bias | mean abs | p90 abs | skill "
        "| mean V | mean G | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for case in args.cases:
        for r in check(case, args.steps, args.n_steps):
            print(
                f"| {r['case']} | {r['fit']} | {r['entries']} | {r['range']:.3f} | "
                f"{r['calibration']:.3f} | {r['bias']:.3f} | {r['mae']:.3f} | {r['p90']:.3f} | "
                f"{r['skill']:.2f} | {r['V']:.3f} | {r['G']:.3f} | {r['seconds']:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
