"""sb3 runs: train a seed group of a configuration in the shared stream, evaluate each seed's
composed policy and tabulate the paper's Table II columns (Section V-D)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from btbench.method import Method
from btbench.sb3.evaluate import ComposedPolicy, evaluate
from btbench.sb3.snapshot import Snapshots
from btbench.sb3.train import Budget, train_group
from btbench.task import EnvTask

EVAL_SEED = 1_000_000  # evaluation episodes never share layouts with training streams


def table2(episodes: pd.DataFrame) -> dict[str, float]:
    """Accumulated reward, success / failure duration (mean, std) and success rate."""
    success = episodes[episodes["success"]]
    failure = episodes[episodes["failure"]]

    def stats(frame: pd.DataFrame, column: str) -> tuple[float, float]:
        if frame.empty:
            return float("nan"), float("nan")
        return float(frame[column].mean()), float(frame[column].std(ddof=0))

    reward_mean, reward_std = stats(episodes, "accumulated_reward")
    success_mean, success_std = stats(success, "length")
    failure_mean, failure_std = stats(failure, "length")
    return {
        "accumulated_reward": reward_mean,
        "accumulated_reward_std": reward_std,
        "success_duration": success_mean,
        "success_duration_std": success_std,
        "failure_duration": failure_mean,
        "failure_duration_std": failure_std,
        "success_rate": float(episodes["success"].mean()),
        "failure_rate": float(episodes["failure"].mean()),
        "timeout_rate": float((~episodes["success"] & ~episodes["failure"]).mean()),
        "episodes": float(len(episodes)),
    }


def run_group(
    task: EnvTask,
    method: Method,
    given: tuple[str, ...],
    budget_raw: dict,
    seeds: list[int],
    folders: list[Path],
    algorithm: str = "ppo",
    save_models: bool = False,
    snapshots: Snapshots | None = None,
) -> list[dict[str, pd.DataFrame] | Exception]:
    """Train the seeds of one configuration together (btbench.sb3.train: train_group), then
    evaluate and tabulate each; one entry per seed, in order: its tables, or the exception that
    ended that seed (the others go on). A seed's models are written to its `folder/models/`
    only when asked (nothing in btbench reads them back). `snapshots`: see train_group."""
    budget = Budget.from_dict(budget_raw)
    seeds = list(seeds)
    trained = train_group(task, method, given, budget, seeds, True, algorithm, snapshots)
    out: list[dict[str, pd.DataFrame] | Exception] = []
    for member, folder in zip(trained, folders, strict=True):
        if isinstance(member, Exception):
            out.append(member)
            continue
        try:
            out.append(_tables(task, method, budget, member, folder, save_models, len(seeds)))
        except Exception as exc:  # noqa: BLE001  one seed's failure is that seed's result
            out.append(exc)
    return out


def _tables(task, method, budget, trained, folder, save_models, batch) -> dict[str, pd.DataFrame]:
    policy = ComposedPolicy(
        trained.controllers, trained.regions, trained.transits, method.transition_steps()
    )
    episodes = evaluate(
        task.make_batch, policy, budget.eval_episodes, EVAL_SEED, slots=task.eval_slots
    )
    if save_models:
        models = folder / "models"
        models.mkdir(exist_ok=True)
        for region, controller in trained.controllers.items():
            name = "single" if method.monolithic else task.region_order[region].replace(" ", "-")
            controller.save(str(models / name))
        for b, controller in trained.transits.items():
            controller.save(str(models / f"transition-{b}"))
    probes = trained.probes.assign(values=[np.asarray(v) for v in trained.probes["values"]])
    metrics = table2(episodes) | {
        "train_seconds": trained.seconds,
        "seed_batch": float(batch),
        "steps": float(probes["step"].max()),
        "env_steps": float(trained.env_steps["total"]),
    }
    return {
        "episodes": episodes,
        "curves": trained.curves,
        "training_episodes": trained.episodes,
        "probes": probes,
        "metrics": pd.DataFrame([metrics]),
        "env_steps": trained.env_steps,  # into the manifest (btbench.runner), not a table
        "resumed_at_steps": trained.resumed,  # likewise
        "boundary_rule_calls": trained.boundary_rule_calls,  # likewise
        "hook_calls": trained.hook_calls,  # likewise
    } | ({"transition_steps": trained.transit_steps} if trained.transits else {})
