"""`btbench report`: aggregate finished run folders into tables (Markdown, CSV) and figures.

Results folders come from other people: what is read, and what is left out with the reason (the
"Not reported" section), is `report_input`'s job; every string from a folder is escaped for the
format it goes into (`escape`); every file is written under the output folder through
`safe_write`, never through a link.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import pandas as pd

from btbench import escape, plots, registry, report_env, report_input, safe_write
from btbench.errors import SpecError
from btbench.report_input import Collected, Skipped
from btbench.suite import builtin_suites, slug
from btbench.suite import load as load_suite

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
# Every table (and column) the report reads of a run: a run lacking one is not reported.
NEEDS: report_input.Needs = {
    "tabular": {
        "metrics": {column: "number" for column, _ in TABULAR_COLUMNS},
        "values": plots.VALUE_COLUMNS,
    },
    "learned": {"metrics": {}, **report_env.TABLES},
}
# What damaged data that passed those checks can still raise while a task is tabulated or drawn.
DATA_ERRORS = (ArithmeticError, LookupError, TypeError, ValueError)


@dataclass(frozen=True)
class Report:
    markdown: Path
    csv: Path
    figures: list[Path]
    table: pd.DataFrame


def fmt(value: object) -> str:
    if isinstance(value, float):
        if value != value:
            return "nan"
        if abs(value) == float("inf"):
            return "inf" if value > 0 else "-inf"
        return f"{value:.4g}" if abs(value) >= 1e-3 or value == 0 else f"{value:.2e}"
    return escape.markdown(value)


def markdown_table(frame: pd.DataFrame, columns: list[tuple[str, str]]) -> str:
    headers = ["configuration"] + [h for _, h in columns]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for _, row in frame.iterrows():
        cells = [escape.markdown(row["configuration"])] + [fmt(row[c]) for c, _ in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write(roots: Path | list[Path], out: Path | None = None) -> Report:
    """One report over the finished runs under one or more sweep folders (e.g. a SAC suite and
    the PPO `pushbox` suite side by side: a task's table then holds the rows of both). Runs that
    cannot be reported are listed with the reason; if none can, `SpecError`."""
    roots = [Path(r) for r in (roots if isinstance(roots, list | tuple) else [roots])]
    for root in roots:
        if not root.exists():
            raise SpecError(f"run folder {str(root)!r} does not exist")
    got = report_input.collect(roots, NEEDS)
    if not got.rows:
        raise SpecError(_nothing_reported(roots, got.skipped))
    table = ordered(pd.DataFrame(got.rows), got.sweeps)
    out = Path(out or roots[0])
    try:
        out.mkdir(parents=True, exist_ok=True)
        figures_dir = safe_write.real_dir(out / "figures")
    except OSError as exc:
        raise SpecError(f"--out {str(out)!r}: cannot write there ({exc.strerror})") from None
    with matplotlib.style.context("default"):  # not the styles of a matplotlibrc in the cwd
        sections, figures, table, skipped = _sections(table, got, figures_dir)
        if table.empty:
            raise SpecError(_nothing_reported(roots, skipped))
        grid, failed = _grid_figures(table, got, figures_dir)
        profile = _profile_figure(table, figures_dir)
    title = "; ".join(_title(s, r) for s, r in zip(got.sweeps, roots, strict=True))
    counted = f"{len(table)} runs reported" + (
        f", {len(skipped)} not (listed under Not reported)." if skipped else "."
    )
    purposes = [
        f"Tier {escape.markdown(s['tier'])}: {escape.markdown(s['purpose'])}"
        for s in got.sweeps
        if s.get("purpose") and s.get("tier")
    ]
    parts = [f"# btbench report: {title}", ""] + [p for line in purposes for p in (line, "")]
    parts += [counted, ""] + sections
    parts += _not_reported(skipped, got.notes)
    figures = grid + figures + profile
    parts += ["## Figures", ""]
    parts += [f"![{escape.markdown(p.stem)}](figures/{p.name})" for p in figures]
    parts += failed
    public = table.drop(columns=[c for c in table.columns if c.startswith("_")])
    public["folder"] = [os.path.relpath(d, os.path.abspath(out)) for d in table["_run_dir"]]
    csv = safe_write.write_text(out / "report.csv", _csv_text(public))
    markdown = safe_write.write_text(out / "report.md", "\n".join(parts) + "\n")
    return Report(markdown=markdown, csv=csv, figures=figures, table=public)


def _sections(
    table: pd.DataFrame, got: Collected, figures_dir: Path
) -> tuple[list[str], list[Path], pd.DataFrame, list[Skipped]]:
    """Each task's Markdown section and figures; a task whose data still breaks the arithmetic
    or the drawing is left out (its runs listed as not reported), the other tasks are not."""
    skipped = list(got.skipped)
    sections: list[str] = []
    figures: list[Path] = []
    learned = sorted(set(table.loc[table["_kind"] != "tabular", "task"].astype(str)))
    # Figure 6 of every learned task, rendered at once (one child process for all)
    pictures = report_env.scenes({t: figures_dir / f"{slug(t)}_scene.png" for t in learned})
    for task, rows in table.groupby("task", sort=True):
        try:
            lines, drawn = _task_section(str(task), rows, got, figures_dir, pictures)
        except DATA_ERRORS as exc:
            why = f"its task could not be reported ({type(exc).__name__}: {exc})"
            skipped += [Skipped(path, why) for path in rows["_shown"]]
            table = table[table["task"] != task]
            continue
        sections += [f"## {escape.markdown(task)}", ""] + lines
        sections += _renamed(got.renamed.get(str(task), []))
        figures += drawn
    return sections, figures, table, skipped


def ordered(table: pd.DataFrame, sweeps: list[dict]) -> pd.DataFrame:
    """Tasks by name, configurations in the order the sweeps list them, then seeds."""
    order = [name for sweep in sweeps for name in sweep.get("configurations", [])]
    rank = {name: i for i, name in reversed(list(enumerate(order)))}
    table["_rank"] = table["_name"].map(rank).fillna(len(rank))
    return table.sort_values(["task", "_rank", "configuration", "seed"]).drop(columns="_rank")


def _title(sweep: dict, root: Path) -> str:
    if sweep.get("suite") and sweep.get("tier"):
        return f"suite {escape.markdown(sweep['suite'])}, tier {escape.markdown(sweep['tier'])}"
    return escape.markdown(root)


def _nothing_reported(roots: list[Path], skipped: list[Skipped]) -> str:
    message = f"no finished runs under {', '.join(repr(str(r)) for r in roots)}"
    if skipped:
        message += f" ({len(skipped)} not reported, e.g. {skipped[0].path}: {skipped[0].reason})"
    return escape.line(message)


def _not_reported(skipped: list[Skipped], notes: list[str]) -> list[str]:
    if not skipped and not notes:
        return []
    lines = [f"- {escape.markdown(s.path)}: {escape.markdown(s.reason)}" for s in skipped]
    lines += [f"- {escape.markdown(note)}" for note in notes]
    return ["## Not reported", ""] + lines + [""]


def _renamed(names: list[tuple[str, list[str]]]) -> list[str]:
    """The note under a table whose rows split one configuration name by identity."""
    lines = [
        f"Not pooled: the name {escape.markdown(name)} stands for {len(labels)} configurations"
        " that differ in more than the seed (fingerprints without the seed), shown as rows "
        + ", ".join(escape.markdown(label) for label in labels)
        + "."
        for name, labels in names
    ]
    return lines + ([""] if lines else [])


def _csv_text(public: pd.DataFrame) -> str:
    """The CSV, its strings made safe to open in a spreadsheet (numbers untouched)."""
    safe = public.copy()
    for column in safe.columns:
        if not pd.api.types.is_numeric_dtype(safe[column]):
            safe[column] = safe[column].map(escape.csv_cell)
    safe.columns = [escape.csv_cell(escape.line(c)) for c in safe.columns]  # metric names too
    return safe.to_csv(index=False)


def _task_section(
    task: str, rows: pd.DataFrame, got: Collected, figures: Path, pictures: dict
) -> tuple[list[str], list[Path]]:
    if rows["_kind"].iloc[0] == "tabular":
        # Tabular runs are exact and seed-free: the mean over seeds is the value.
        metric_columns = [c for c, _ in TABULAR_COLUMNS]
        per_config = rows.groupby("configuration", sort=False)[metric_columns].mean()
        lines = [markdown_table(per_config.reset_index(), TABULAR_COLUMNS), ""]
        return lines + _best_sweep_points(rows), []
    return _env_section(task, rows, got, figures, pictures[task])


def vf_distance_tables(sweep: Path) -> dict[Path, pd.DataFrame]:
    """Run folder -> its `vf_distance` table (step, layout, distance; empty for single), for
    every learned run under `sweep` that has probe values: what a committed reference keeps
    instead of the raw probes (results/copy_sweep.py), and what a report of it then reads."""
    got = report_input.collect([Path(sweep)], NEEDS)
    table = pd.DataFrame(got.rows)
    out: dict[Path, pd.DataFrame] = {}
    if table.empty:
        return out
    for task, rows in table[table["_kind"] == "learned"].groupby("task", sort=True):
        runs = env_runs(rows, got)
        layouts = registry.task(str(task)).probe_layouts
        found = report_env.layout_tables(runs, layouts)
        empty = pd.DataFrame({"step": [], "layout": [], "distance": []})
        for i, row in enumerate(rows.to_dict("records")):
            if "probes" in got.tables[row["_run_dir"]]:
                out[Path(row["_run_dir"])] = found.get(i, empty)
    return out


def env_runs(rows: pd.DataFrame, got: Collected) -> list[report_env.Run]:
    """The learned runs of `rows` (collected report rows) as the report's Run records."""
    return [
        report_env.Run(
            configuration=row["configuration"],
            method=row["method"],
            given=tuple(g for g in row["given"].split(",") if g),
            seed=int(row["seed"]),
            tables=got.tables[row["_run_dir"]],
            algorithm=row["algorithm"],
            params=json.loads(row["params"]),
            tier=row["tier"],
        )
        for row in rows.to_dict("records")
    ]


def _env_section(
    task: str, rows: pd.DataFrame, got: Collected, figures: Path, scene: tuple
) -> tuple[list[str], list[Path]]:
    runs = env_runs(rows, got)
    loaded = registry.task(task)
    named = [tuple(p) for sweep in got.sweeps for p in sweep.get("contrasts", [])]
    calibration = {s for sweep in got.sweeps for s in calibration_seeds(sweep)}
    lines, drawn = report_env.section(
        task,
        runs,
        loaded.probe_layouts,
        figures,
        loaded.paper_table,
        rules=loaded.contrasts,
        named=named,
        calibration_seeds=calibration,
        step_scale=loaded.paper_steps_per_step,
    )
    picture, why = scene  # its Figure 6, or why there is none
    if picture is None:
        print(escape.line(why))
        lines.append(f"({escape.markdown(why)})")
    else:
        drawn.append(picture)
    return lines + [""], drawn


def calibration_seeds(sweep: dict) -> list[int]:
    """The sweep's calibration seeds; for a sweep written before they were recorded, those of
    the built-in suite of its name (none for another suite)."""
    if "calibration_seeds" in sweep:
        return sweep["calibration_seeds"]
    if sweep.get("suite") in builtin_suites():
        return list(load_suite(sweep["suite"]).calibration_seeds)
    return []


def _best_sweep_points(rows: pd.DataFrame) -> list[str]:
    """For each method run at several parameter points: its best point and the gap left."""
    lines = []
    for method, group in rows.groupby("method", sort=False):
        swept = group[group["configuration"].str.contains("=", regex=False)]
        swept = swept.dropna(subset=["expected_return"])
        if swept["configuration"].nunique() < 2:
            continue
        best = swept.loc[swept["expected_return"].idxmax()]
        lines.append(
            f"{escape.markdown(method)}: best of {swept['configuration'].nunique()} points is "
            f"{escape.markdown(best['configuration'])} with expected return "
            f"{fmt(best['expected_return'])}, "
            f"{fmt(best['optimal_return'] - best['expected_return'])} below the optimum "
            f"(max over states of V* - V_pi: {fmt(best['suboptimality_max'])})."
        )
    return lines + ([""] if lines else [])


def _profile_figure(table: pd.DataFrame, where: Path) -> list[Path]:
    """Performance profiles of the learned rows across their tasks (per-seed success rates)."""
    learned = table[(table["_kind"] == "learned")].dropna(subset=["success_rate"])
    scores = {
        str(name): [
            group["success_rate"].to_numpy(dtype=float) for _, group in rows.groupby("task")
        ]
        for name, rows in learned.groupby("configuration", sort=False)
    }
    if not scores:
        return []
    return [report_env.performance_profiles(scores, where / "performance_profiles.png")]


def _grid_figures(table: pd.DataFrame, got: Collected, where: Path) -> tuple[list[Path], list[str]]:
    """Per grid task: V* and the V_config of each configuration that is not a sweep point
    (first seed); Figures 1 and 2 of the paper when the fig1 runs are there. Also the lines
    that say which figures damaged values kept from being drawn."""
    by_task: dict[str, dict[str, pd.DataFrame]] = {}
    for row in table[table["_kind"] == "tabular"].sort_values("seed").to_dict("records"):
        config, task = row["configuration"], row["task"]
        values = got.tables[row["_run_dir"]]["values"]
        if "=" in config or config in by_task.get(task, {}):
            continue
        if plots.is_grid(values):
            by_task.setdefault(task, {})[config] = values
    jobs: list[tuple[str, Callable[..., Path], tuple]] = [
        (task, plots.task_heatmaps, (runs, f"{task}: value functions", where / f"{slug(task)}.png"))
        for task, runs in sorted(by_task.items())
    ]
    fig1a, fig1b = by_task.get("gridrooms-fig1-a", {}), by_task.get("gridrooms-fig1-b", {})
    paper = (("figure1", plots.figure1, "local"), ("figure2", plots.figure2, "vf-chained"))
    for name, draw, config in paper:
        if config in fig1a and config in fig1b:
            jobs.append((name, draw, (fig1a[config], fig1b[config], where / f"{name}.png")))
    figures, failed = [], []
    for name, draw, args in jobs:
        try:
            figures.append(draw(*args))
        except DATA_ERRORS as exc:  # a damaged values table: the other figures are drawn
            failed.append(f"({escape.markdown(name)} not drawn: {escape.markdown(exc)})")
    return figures, failed
