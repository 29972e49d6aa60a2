"""results/copy_sweep.py keeps a run's training curves binned (a reference's size), and the
report draws a binned copy as it draws the original."""

import importlib.util
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from btbench import report_env
from btbench.cli import main

SCRIPT = Path(__file__).parents[1] / "results" / "copy_sweep.py"


def _copy_sweep():
    spec = importlib.util.spec_from_file_location("copy_sweep", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _curves(rng, n=6000) -> pd.DataFrame:
    step = np.sort(rng.integers(0, 1_000_000, n))
    regions = rng.choice(["move to", "push"], n)
    ret = np.tanh(step / 3e5) + 0.3 * rng.standard_normal(n) - (regions == "push")
    return pd.DataFrame({"step": step, "stage": 0, "region": regions, "return": ret, "length": 20})


def test_binned_curves_keep_each_groups_episodes_and_mean():
    cs = _copy_sweep()
    curves = _curves(np.random.default_rng(0))
    binned = cs.bin_curves(curves)
    for region, group in curves.groupby("region"):
        mine = binned[binned["region"] == region]
        assert len(mine) <= cs.CURVE_BINS and mine["episodes"].sum() == len(group)
        mean = np.average(mine["return"], weights=mine["episodes"])
        assert abs(mean - group["return"].mean()) < 1e-9
        assert (
            group["step"].min() <= mine["step"].min() <= mine["step"].max() <= group["step"].max()
        )
    small = curves.head(50)  # kept as it is, grouped
    kept = cs.bin_curves(small).drop(columns="episodes")
    order = ["region", "step", "return"]
    pd.testing.assert_frame_equal(
        kept.sort_values(order).reset_index(drop=True),
        small.sort_values(order).reset_index(drop=True),
    )


def test_the_training_figure_reads_binned_curves_as_the_originals():
    cs = _copy_sweep()
    rng = np.random.default_rng(1)
    runs, copies = [], []
    for seed in (0, 1, 2):
        curves = _curves(rng)
        for out, table in ((runs, curves), (copies, cs.bin_curves(curves))):
            out.append(report_env.Run("c", "local", (), seed, {"curves": table}))
    # The figure's 30 bins span the steps it is given: a copy's start a little later, so its
    # bin centres shift by a fraction of a bin; compared at the nearest centre.
    original, copy = report_env._seed_curves(runs), report_env._seed_curves(copies)
    assert len(original) == len(copy)
    merged = pd.merge_asof(
        original.sort_values("step"),
        copy.sort_values("step"),
        on="step",
        by=["seed", "stage", "region"],
        direction="nearest",
        suffixes=("", "_copy"),
    )
    assert (merged["return"] - merged["return_copy"]).abs().max() < 0.1


TINY = """name = "tiny"
tasks = ["pushbox"]
seeds = [0]
[tiers.smoke]
steps = 64
n_envs = 2
n_steps = 8
checkpoints = 2
eval_episodes = 4
[[configuration]]
name = "Local"
method = "local"
[[configuration]]
name = "Single"
method = "single"
"""


def test_a_backup_of_a_running_sweep_lets_later_runs_get_their_vf_distance(tmp_path):
    """A backup made while a sweep runs keeps the single policy's last probe values; a chained
    run finishing later, in a folder restored from that backup, gets the VF distance it would
    have had in the original sweep; a copy of the copy keeps its binned curves and summaries."""
    cs = _copy_sweep()
    suite, sweep = tmp_path / "tiny.toml", tmp_path / "sweep"
    suite.write_text(TINY)
    assert main(["run", str(suite), "--out", str(sweep), "--workers", "1"]) == 0
    local, single = sweep / "pushbox" / "Local" / "seed-0", sweep / "pushbox" / "Single" / "seed-0"
    # The backup, made when only single had finished (local's folder held back).
    held = tmp_path / "held"
    shutil.move(local, held)
    backup = tmp_path / "backup"
    cs.copy_sweep(sweep, backup, single_final_probes=True)
    kept = pd.read_parquet(backup / "pushbox" / "Single" / "seed-0" / "probes.parquet")
    last = pd.read_parquet(single / "probes.parquet")["step"].max()
    assert len(kept) == 1 and kept["step"].iloc[0] == last
    # Next session: the sweep folder restored from the backup, local finishes there.
    shutil.move(held, backup / "pushbox" / "Local" / "seed-0")
    again = tmp_path / "again"
    cs.copy_sweep(backup, again)
    shutil.move(backup / "pushbox" / "Local" / "seed-0", local)
    whole = tmp_path / "whole"
    cs.copy_sweep(sweep, whole)  # what a copy of the sweep never interrupted holds
    name = Path("pushbox") / "Local" / "seed-0" / "vf_distance.parquet"
    pd.testing.assert_frame_equal(pd.read_parquet(again / name), pd.read_parquet(whole / name))
    assert not (whole / "pushbox" / "Single" / "seed-0" / "probes.parquet").exists()
    # A copy of a copy: binned curves and stored summaries as they were.
    twice = tmp_path / "twice"
    cs.copy_sweep(whole, twice)
    for table in ("curves.parquet", "vf_distance.parquet"):
        path = Path("pushbox") / "Local" / "seed-0" / table
        pd.testing.assert_frame_equal(pd.read_parquet(twice / path), pd.read_parquet(whole / path))
