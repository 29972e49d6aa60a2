"""Copy a sweep's report and its finished runs' small tables into the repository (the rule of
results/README.md: manifests, metrics, evaluation episodes, per-checkpoint curves and the
value-function distance per probe layout and checkpoint, `vf_distance.parquet`; never models,
raw probe values or per-episode training logs). The training curves are binned: per stage and
region, at most CURVE_BINS bins of equal step width, each the mean return and length of its
region episodes with their count (a nightly push-box run has about 43,000 region episodes,
455 KB; the report's training figure draws 30 bins). Unfinished runs (`.partial`) are skipped;
running it again after more runs finish adds them, and a run that is itself a copy (binned
curves, a stored `vf_distance` table) is copied as it is. `btbench report DEST` reads the copy.

`--single-final-probes` also keeps, for the single policy's runs, the probe values of their last
checkpoint (250 KB per push-box run): the reference each chained run's VF distance is measured
against, so that a backup of a sweep that is still running lets runs that finish later, in
another session, get their `vf_distance` table (results/README.md, "sweeps").

    btbench report SWEEP && python results/copy_sweep.py SWEEP DEST
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from btbench.report import vf_distance_tables
from btbench.storage import complete_runs, read_manifest

REPORT = ("report.csv", "report.md", "sweep.json")
TABLES = ("manifest.json", "metrics.parquet", "episodes.parquet")
CURVE_BINS = 300


def bin_curves(curves: pd.DataFrame, bins: int = CURVE_BINS) -> pd.DataFrame:
    """Per (stage, region): the region episodes in at most `bins` bins of equal step width,
    each row the bin's mean step, return and length and its number of `episodes` (a group
    with no more rows than bins is kept as it is, with `episodes` 1)."""
    parts = []
    for (stage, region), group in curves.groupby(["stage", "region"], sort=True):
        if len(group) <= bins:
            parts.append(group.assign(episodes=1))
            continue
        edges = np.linspace(group["step"].min(), group["step"].max() + 1, bins + 1)
        which = np.clip(np.digitize(group["step"], edges) - 1, 0, bins - 1)
        binned = group.groupby(which).agg(
            step=("step", "mean"),
            ret=("return", "mean"),
            length=("length", "mean"),
            episodes=("return", "size"),
        )
        binned = binned.rename(columns={"ret": "return"}).assign(stage=stage, region=region)
        parts.append(binned.reset_index(drop=True))
    if not parts:
        return curves.assign(episodes=pd.Series(dtype=np.int64))
    columns = [*curves.columns, "episodes"]
    return pd.concat(parts, ignore_index=True)[columns]


def copy_sweep(sweep: Path, dest: Path, single_final_probes: bool = False) -> list[Path]:
    """The finished runs copied (as paths relative to the sweep)."""
    if not (sweep / "sweep.json").is_file():
        raise SystemExit(f"{sweep}: not a sweep folder (no sweep.json)")
    dest.mkdir(parents=True, exist_ok=True)
    for name in REPORT:
        if (sweep / name).is_file():
            shutil.copy2(sweep / name, dest / name)
    if (sweep / "figures").is_dir():
        shutil.copytree(sweep / "figures", dest / "figures", dirs_exist_ok=True)
    copied = []
    summaries = {run.resolve(): table for run, table in vf_distance_tables(sweep).items()}
    for run in complete_runs(sweep):
        relative = run.relative_to(sweep)
        (dest / relative).mkdir(parents=True, exist_ok=True)
        for name in TABLES:
            if (run / name).is_file():
                shutil.copy2(run / name, dest / relative / name)
        if (run / "curves.parquet").is_file():
            curves = pd.read_parquet(run / "curves.parquet")
            if "episodes" not in curves:  # not binned yet
                curves = bin_curves(curves)
            curves.to_parquet(dest / relative / "curves.parquet", index=False)
        if run.resolve() in summaries:
            summaries[run.resolve()].to_parquet(
                dest / relative / "vf_distance.parquet", index=False
            )
        elif (run / "vf_distance.parquet").is_file():  # a copy: its stored summary
            shutil.copy2(run / "vf_distance.parquet", dest / relative / "vf_distance.parquet")
        if single_final_probes and _is_single(run) and (run / "probes.parquet").is_file():
            probes = pd.read_parquet(run / "probes.parquet")
            last = probes[probes["step"] == probes["step"].max()]
            last.to_parquet(dest / relative / "probes.parquet", index=False)
        copied.append(relative)
    return copied


def _is_single(run: Path) -> bool:
    manifest = read_manifest(run) or {}
    return manifest.get("config", {}).get("method") == "single"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path)
    parser.add_argument("dest", type=Path)
    parser.add_argument(
        "--single-final-probes",
        action="store_true",
        help="keep the single policy's last probe values (backups of a running sweep)",
    )
    args = parser.parse_args()
    copied = copy_sweep(args.sweep.resolve(), args.dest.resolve(), args.single_final_probes)
    size = sum(f.stat().st_size for f in args.dest.rglob("*") if f.is_file())
    print(f"{len(copied)} finished runs copied to {args.dest} ({size / 2**20:.1f} MiB in all)")


if __name__ == "__main__":
    main()
