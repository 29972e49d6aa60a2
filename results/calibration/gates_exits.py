"""Split a pushbox-gates sweep's evaluation episodes by which of the pen's exits is the better
one in their layout, and print per run, for each side: how many episodes left by the better
exit, by the worse one or never left the pen, and the success rate of each.

A layout's better exit comes from the scene (`tasks/pushbox/gates.py::better_exit`), from the
episode's evaluation seed.

    python results/calibration/gates_exits.py SWEEP [--task pushbox-gates]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from btbench import registry
from btbench.suite import slug
from btbench.tasks.pushbox.gates import BOTTOM, TOP, better_exit

NAMES = {TOP: "top", BOTTOM: "bottom"}


def better_exits(task_name: str, seeds: np.ndarray) -> pd.Series:
    """Each evaluation seed's better exit, from the layout that seed resets to."""
    task = registry.task(task_name)
    core = task.make_batch(len(seeds))
    core.reset(np.arange(len(seeds)), seeds.astype(int).tolist())
    return pd.Series([NAMES[int(b)] for b in better_exit(core.goal)], index=seeds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path)
    parser.add_argument("--task", default="pushbox-gates")
    args = parser.parse_args()
    folder = args.sweep / slug(args.task)
    runs = {
        str(path.parent.relative_to(folder)): pd.read_parquet(path)
        for path in sorted(folder.glob("*/seed-*/episodes.parquet"))
    }
    if not runs:
        raise SystemExit(f"no finished runs of {args.task} under {args.sweep}")
    seeds = np.unique(np.concatenate([e.seed.to_numpy() for e in runs.values()]))
    better = better_exits(args.task, seeds)
    print("per run; per layout side (its better exit): episodes by better / worse exit / none")
    print("(success % of each in brackets)")
    for name, episodes in runs.items():
        side = episodes.seed.map(better)
        took = episodes.exit.where(episodes.exit.notna(), "none")
        kind = took.where(took == "none", (took == side).map({True: "better", False: "worse"}))
        parts = []
        for s in sorted(side.unique()):
            here = side == s
            cells = []
            for k in ("better", "worse", "none"):
                mask = here & (kind == k)
                rate = f" ({100 * episodes.success[mask].mean():.0f})" if mask.any() else ""
                cells.append(f"{int(mask.sum())}{rate}")
            parts.append(f"{s} {int(here.sum())}: " + " / ".join(cells))
        print(f"{name:<30} " + "; ".join(parts))


if __name__ == "__main__":
    main()
