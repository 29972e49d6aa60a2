"""One tabular run: solve a configuration exactly and tabulate values and metrics."""

from __future__ import annotations

import numpy as np
import pandas as pd

from btbench.method import Method
from btbench.metrics import expect, value_distance
from btbench.tabular.solve import solve
from btbench.task import TabularTask


def run(task: TabularTask, method: Method, given: tuple[str, ...]) -> dict[str, pd.DataFrame]:
    """`values`: one row per state; `metrics`: one row of the report's columns.

    The exact counterparts of the evaluation metrics: expected return from the start
    distribution (the task's global reward, P0), success probability, expected episode length,
    and the distance of the region value estimates V_config to V* over live states.
    """
    solution = solve(task, method, given)
    live = ~task.mdp.terminal
    start = task.start
    names = np.array(task.region_order + ("(terminal)",))
    values = pd.DataFrame(
        {
            "state": np.arange(task.mdp.n_states),
            "region": names[task.region],
            "v_config": solution.value,
            "v_true": solution.true_value,
            "v_star": solution.optimum,
            "action": solution.policy,
            "start": start,
        }
    )
    if task.grid is not None:
        values["row"] = task.grid.cells[:, 0]
        values["col"] = task.grid.cells[:, 1]
        values["layer"] = task.grid.layers
        labels = task.grid.labels
        values["mark"] = [labels.get((int(r), int(c)), "") for r, c in task.grid.cells]
    vf_max, vf_mean = value_distance(solution.value[live], solution.optimum[live])
    gap = solution.optimum[live] - solution.true_value[live]
    metrics = pd.DataFrame(
        [
            {
                "expected_return": expect(start, solution.true_value),
                "optimal_return": expect(start, solution.optimum),
                "success_rate": expect(start, solution.outcome.success),
                "mean_episode_length": expect(start, solution.outcome.length),
                "vf_max_abs": vf_max,
                "vf_mean_abs": vf_mean,
                "suboptimality_max": float(np.max(gap)),
            }
        ]
    )
    return {"values": values, "metrics": metrics}
