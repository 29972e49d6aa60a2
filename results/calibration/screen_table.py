"""Print a calibration screen's table: per task, configuration and seed, the evaluation's
success / failure / time-out rates and the training curves' mean return per region in bins of
env steps (up to `--until`, so a longer run's first steps compare with a shorter screen).

    python results/calibration/screen_table.py SWEEP [SWEEP ...] [--bin 500000] [--until 1000000]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd


def rows(sweep: Path, bin_steps: int, until: int) -> list[dict]:
    out = []
    for manifest in sorted(sweep.glob("*/*/seed-*/manifest.json")):
        run = manifest.parent
        task, config, seed = run.parent.parent.name, run.parent.name, run.name
        if not (run / "metrics.parquet").exists():
            continue
        metrics = pd.read_parquet(run / "metrics.parquet").iloc[-1]
        row = {
            "task": task,
            "config": config[:24],
            "seed": seed.removeprefix("seed-"),
            "env_steps": int(metrics["env_steps"]),
            "success %": round(100 * metrics["success_rate"], 1),
            "failure %": round(100 * metrics["failure_rate"], 1),
            "timeout %": round(100 * metrics["timeout_rate"], 1),
        }
        curves = pd.read_parquet(run / "curves.parquet")
        curves = curves[curves.step < until]
        means = curves.groupby(["region", curves.step // bin_steps])["return"].mean()
        for (region, b), value in means.items():
            row[f"{region} {b * bin_steps // 1000}k"] = round(float(value), 2)
        out.append(row)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweeps", nargs="+", type=Path)
    parser.add_argument("--bin", type=int, default=500_000)
    parser.add_argument("--until", type=int, default=1_000_000)
    args = parser.parse_args()
    table = pd.DataFrame([r for s in args.sweeps for r in rows(s, args.bin, args.until)])
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(table.to_string(index=False))


if __name__ == "__main__":
    main()
