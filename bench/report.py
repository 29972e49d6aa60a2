"""`btbench report`: aggregate finished run folders into tables (Markdown, CSV) and figures."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from btbench import plots, registry, report_env
from btbench.errors import SpecError
from btbench.storage import complete_runs, read_manifest
from btbench.suite import slug

KEYS = ["task", "configuration", "method", "seed", "tier"]
# (column, header) of the tabular report, in order.
TABULAR_COLUMNS = [
    ("expected_return", "expected return"),
    ("optimal_return", "optimum"),
    ("success_rate", "success rate"),
    ("mean_episode_length", "mean episode length"),
    ("vf_max_abs", "max abs(V_config - V*)"),
    ("vf_mean_abs", "mean abs(V_config - V*)"),
    ("suboptimality_max", "max (V* - V_pi)"),
]


@dataclass(frozen=True)
class Report:
    markdown: Path
    csv: Path
    figures: list[Path]
    table: pd.DataFrame


def collect(root: Path) -> pd.DataFrame:
    """One row per finished run: its configuration keys, metrics, wall time and folder."""
    rows = []
    for run_dir in complete_runs(root):
        manifest = read_manifest(run_dir) or {}
        config = manifest["config"]
        metrics_path = run_dir / "metrics.parquet"
        if not metrics_path.exists():
            continue
        metrics = pd.read_parquet(metrics_path).iloc[0].to_dict()
        row = {k: config[k] for k in KEYS} | metrics
        row["given"] = ",".join(config.get("given", []))
        row["algorithm"] = config.get("algorithm") or "ppo"  # older manifests have none: PPO
        row["params"] = json.dumps(config.get("params", {}), sort_keys=True)
        row["seconds"] = manifest.get("timings", {}).get("seconds")
        row["folder"] = str(run_dir)
        rows.append(row)
    return pd.DataFrame(rows)


def _fmt(value: object) -> str:
    if isinstance(value, float):
        if value != value:
            return "nan"
        if abs(value) == float("inf"):
            return "inf" if value > 0 else "-inf"
        return f"{value:.4g}" if abs(value) >= 1e-3 or value == 0 else f"{value:.2e}"
    return str(value)


def markdown_table(frame: pd.DataFrame, columns: list[tuple[str, str]]) -> str:
    headers = ["configuration"] + [h for _, h in columns]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for _, row in frame.iterrows():
        cells = [row["configuration"]] + [_fmt(row[c]) for c, _ in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write(roots: Path | list[Path], out: Path | None = None) -> Report:
    """One report over the finished runs under one or more sweep folders (e.g. a SAC suite and
    the PPO `pushbox` suite side by side: a task's table then holds the rows of both)."""
    roots = [Path(r) for r in (roots if isinstance(roots, list | tuple) else [roots])]
    for root in roots:
        if not root.exists():
            raise SpecError(f"run folder {str(root)!r} does not exist")
    table = pd.concat([collect(root) for root in roots], ignore_index=True)
    if table.empty:
        raise SpecError(f"no finished runs under {', '.join(repr(str(r)) for r in roots)}")
    out = Path(out or roots[0])
    out.mkdir(parents=True, exist_ok=True)
    sweeps = [_sweep_info(root) for root in roots]
    order = [name for sweep in sweeps for name in sweep.get("configurations", [])]
    rank = {name: i for i, name in reversed(list(enumerate(order)))}
    table["_rank"] = table["configuration"].map(rank).fillna(len(rank))
    table = table.sort_values(["task", "_rank", "configuration", "seed"]).drop(columns="_rank")
    title = "; ".join(
        f"suite {s['suite']}, tier {s['tier']}" if s else str(r)
        for s, r in zip(sweeps, roots, strict=True)
    )
    parts = [f"# btbench report: {title}", ""]
    metric_columns = [c for c, _ in TABULAR_COLUMNS]
    env_figures: list[Path] = []
    for task, rows in table.groupby("task", sort=True):
        parts += [f"## {task}", ""]
        if "optimal_return" in rows and rows["optimal_return"].notna().all():
            # Tabular runs are exact and seed-free: the mean over seeds is the value.
            per_config = rows.groupby("configuration", sort=False)[metric_columns].mean()
            parts += [markdown_table(per_config.reset_index(), TABULAR_COLUMNS), ""]
            parts += _best_sweep_points(rows)
        else:
            lines, drawn = _env_section(str(task), rows, out / "figures")
            parts += lines
            env_figures += drawn
    markdown = out / "report.md"
    csv = out / "report.csv"
    table.to_csv(csv, index=False)
    figures = _grid_figures(table, out / "figures") + env_figures
    parts += ["## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in figures]
    markdown.write_text("\n".join(parts) + "\n")
    return Report(markdown=markdown, csv=csv, figures=figures, table=table)


def _env_section(task: str, rows: pd.DataFrame, figures: Path) -> tuple[list[str], list[Path]]:
    runs = [
        report_env.Run(
            configuration=row.configuration,
            method=row.method,
            given=tuple(g for g in row.given.split(",") if g),
            seed=int(row.seed),
            folder=Path(row.folder),
            algorithm=row.algorithm,
            params=json.loads(row.params),
        )
        for row in rows.itertuples()
    ]
    loaded = registry.task(task)
    lines, drawn = report_env.section(task, runs, loaded.probe_layouts, figures, loaded.paper_table)
    picture, why = report_env.scene(task, figures / f"{slug(task)}_scene.png")
    if picture is None:
        print(why)
        lines.append(f"({why})")
    else:
        drawn.append(picture)
    return lines + [""], drawn


def _sweep_info(root: Path) -> dict:
    try:
        return json.loads((root / "sweep.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _best_sweep_points(rows: pd.DataFrame) -> list[str]:
    """For each method run at several parameter points: its best point and the gap left."""
    lines = []
    for method, group in rows.groupby("method", sort=False):
        swept = group[group["configuration"].str.contains("=", regex=False)]
        if swept["configuration"].nunique() < 2:
            continue
        best = swept.loc[swept["expected_return"].idxmax()]
        lines.append(
            f"{method}: best of {swept['configuration'].nunique()} points is "
            f"`{best['configuration']}` with expected return {_fmt(best['expected_return'])}, "
            f"{_fmt(best['optimal_return'] - best['expected_return'])} below the optimum "
            f"(max over states of V* - V_pi: {_fmt(best['suboptimality_max'])})."
        )
    return lines + ([""] if lines else [])


def _grid_figures(table: pd.DataFrame, where: Path) -> list[Path]:
    """Per grid task: V* and the V_config of each configuration that is not a sweep point
    (first seed); Figures 1 and 2 of the paper when the fig1 runs are there."""
    by_task: dict[str, dict[str, pd.DataFrame]] = {}
    for row in table.sort_values("seed").itertuples():
        config = row.configuration
        values_path = Path(row.folder) / "values.parquet"
        if "=" in config or config in by_task.get(row.task, {}) or not values_path.exists():
            continue
        values = pd.read_parquet(values_path)
        if plots.is_grid(values):
            by_task.setdefault(row.task, {})[config] = values
    figures = [
        plots.task_heatmaps(runs, f"{task}: value functions", where / f"{slug(task)}.png")
        for task, runs in sorted(by_task.items())
    ]
    fig1a, fig1b = by_task.get("gridrooms-fig1-a", {}), by_task.get("gridrooms-fig1-b", {})
    if "local" in fig1a and "local" in fig1b:
        figures.append(plots.figure1(fig1a["local"], fig1b["local"], where / "figure1.png"))
    if "vf-chained" in fig1a and "vf-chained" in fig1b:
        figures.append(
            plots.figure2(fig1a["vf-chained"], fig1b["vf-chained"], where / "figure2.png")
        )
    return figures
