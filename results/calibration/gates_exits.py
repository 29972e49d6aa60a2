"""Split a pushbox-gates sweep's evaluation episodes by which of the pen's exits is the better
one in their layout, and print per run, for each side: how many episodes left by the better
exit, by the worse one or never left the pen, and the success rate of each.

Episode k starts from the same layout in every run of a sweep (the evaluation layouts are
seeded by episode), so a layout's better exit is read from any run that left the pen in that
episode (`exit` and `better_exit` in `episodes.parquet`); episodes no run left are "unknown".

    python results/calibration/gates_exits.py SWEEP [--task pushbox-gates]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from btbench.suite import slug

OTHER = {"top": "bottom", "bottom": "top"}


def better_exits(runs: dict[str, pd.DataFrame]) -> pd.Series:
    """Each evaluation seed's better exit, from the runs that left the pen there."""
    seen = []
    for episodes in runs.values():
        left = episodes[episodes.exit.notna()]
        better = left.exit.where(left.better_exit, left.exit.map(OTHER))
        seen.append(pd.Series(better.to_numpy(), index=left.seed.to_numpy()))
    table = pd.concat(seen)
    table = table[~table.index.duplicated()]
    return table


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
    better = better_exits(runs)
    print("per run; per layout side (its better exit): episodes by better / worse exit / none")
    print("(success % of each in brackets)")
    for name, episodes in runs.items():
        side = episodes.seed.map(better).fillna("unknown")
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
