"""What the next room's value says about room 1's doors on a pointmaze layout, from a live run
folder's probes (`probes.parquet`: the BT's value at the probe states, the last checkpoint).

For each door out of room 1 (a cell of room 2), the mean value at the probe states within
0.3 m of its centre, per run, beside the door's distance to the next room's exit (the target
in the last room) and to the target. A door that is farther from what comes next gives the
next region more progress reward to collect on its way (PROGRESS_PER_METRE per metre closer
to its exit), so a value that grows with that distance prefers the worse door. Under the
reward's revision 1 (potential-based progress) the boundary values read V + Phi: column
`read` is the value a look-ahead reads at the door (revision 0: V itself). With
`--episodes` it also pairs each configuration's evaluation episodes with Local's (the same
start: btbench.sb3.evaluate), split by whether the start's nearest door is also the better
one (pointmaze_headroom.py's geometry).

    python results/calibration/pointmaze_door_values.py SWEEP LAYOUT [--episodes]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import pointmaze_headroom as geometry

from btbench import registry
from btbench.storage import read_manifest
from btbench.tasks.pointmaze.env import LAYOUTS, PointMazeRoomsEnv, position

NEAR = 0.3  # m: a probe state this close to a door's centre counts as at the door


def door_values(sweep: Path, name: str) -> pd.DataFrame:
    maze = LAYOUTS[name].maze
    task = registry.task(f"pointmaze:{name}")
    obs = task.probe_observations()
    xy = position(obs, maze)
    doors = geometry.door_cells(maze.room)
    centres = maze.xy(np.array(doors))
    at = [np.flatnonzero(np.linalg.norm(xy - c, axis=1) < NEAR) for c in centres]
    targets = np.array(list(LAYOUTS[name].targets().values()))
    onward = maze.exits.get(2, targets)  # the last room's exit is its target (the mix: either)
    rows = []
    for run in sorted((sweep / f"pointmaze_{name}").glob("*/seed-*")):
        if run.name.endswith(".partial") or not (run / "probes.parquet").exists():
            continue
        values = np.asarray(pd.read_parquet(run / "probes.parquet")["values"].iloc[-1])
        revision = read_manifest(run)["config"].get("task_revision", 0)
        for door, centre, where in zip(doors, centres, at, strict=True):
            phi = task.potential(1, obs[where]) if revision else np.zeros(len(where))
            rows.append(
                {
                    "configuration": run.parent.name,
                    "seed": run.name,
                    "door": str(door),
                    "to next exit m": float(np.linalg.norm(onward - centre, axis=1).min()),
                    "to target m": float(np.linalg.norm(targets - centre, axis=1).min()),
                    "value": float(values[where].mean()),
                    "read": float((values[where] + phi).mean()),
                }
            )
    return pd.DataFrame(rows)


def paired_lengths(sweep: Path, name: str) -> pd.DataFrame:
    """Each evaluation episode's length beside Local's on the same start, with the start's
    nearest-door and best path lengths (m)."""
    paths = geometry.per_start(name)
    cells = list(paths)
    env = PointMazeRoomsEnv(name)
    centres = env.maze.xy(np.array(cells))
    start_cell: dict[int, tuple[int, int]] = {}  # every configuration plays the same seeds

    def cell_of(seed: int) -> tuple[int, int]:
        if seed not in start_cell:
            env.reset(seed=seed)
            start = env.raw.point_env.data.qpos[:2]
            start_cell[seed] = cells[int(np.linalg.norm(centres - start, axis=1).argmin())]
        return start_cell[seed]

    rows = []
    for run in sorted((sweep / f"pointmaze_{name}").glob("*/seed-*")):
        if run.name.endswith(".partial"):
            continue
        episodes = pd.read_parquet(run / "episodes.parquet")
        for seed, length in zip(episodes["seed"], episodes["length"], strict=True):
            nearest, best = paths[cell_of(int(seed))]
            rows.append((run.parent.name, run.name, int(seed), int(length), nearest, best))
    d = pd.DataFrame(rows, columns=["configuration", "run", "seed", "length", "nearest", "best"])
    d["nearest is worse"] = d["nearest"] - d["best"] > 1e-9
    return d


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path)
    parser.add_argument("layout", choices=sorted(LAYOUTS))
    parser.add_argument("--episodes", action="store_true")
    args = parser.parse_args()
    values = door_values(args.sweep, args.layout)
    keys = ["configuration", "door", "to next exit m", "to target m"]
    for column in ("value", "read"):
        print(f"{column}:")
        table = values.groupby(keys)[column].agg(["mean", "min", "max", "count"])
        print(table.round(3).to_string())
    if not args.episodes:
        return
    d = paired_lengths(args.sweep, args.layout)
    wide = d.pivot_table(index=["run", "seed"], columns="configuration", values="length")
    if "Local_SAC" not in wide.columns:
        print("\nlengths not paired: no finished Local (SAC) run on this layout yet")
        return
    split = d.drop_duplicates(["run", "seed"]).set_index(["run", "seed"])["nearest is worse"]
    for config in (c for c in wide.columns if c != "Local_SAC"):
        diff = (wide[config] - wide["Local_SAC"]).rename(f"{config} - Local_SAC")
        summary = diff.groupby(split).describe(percentiles=[0.25, 0.5, 0.75]).round(2)
        print(f"\nlength, {config} - Local_SAC, by whether the nearest door is worse:")
        print(summary.to_string())


if __name__ == "__main__":
    main()
