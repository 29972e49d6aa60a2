"""Report section of a learned (env) task: the paper's Table II with CIs across seeds, and
Figures 6 (scene), 8-9 (training reward per sub-behaviour) and 10 (value-function distance)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402

from btbench import contrasts, safe_write  # noqa: E402
from btbench.escape import markdown, mpl  # noqa: E402
from btbench.metrics import (  # noqa: E402
    bootstrap_ci,
    iqm,
    layout_ci,
    layout_distances,
    performance_profile,
    stratified_bootstrap_ci,
)
from btbench.suite import slug  # noqa: E402

# The tables (and their columns' kinds) a learned run must have to be reported.
TABLES = {
    "episodes": {
        "success": "bool",
        "failure": "bool",
        "accumulated_reward": "number",
        "length": "number",
    },
    "curves": {"step": "number", "stage": "any", "region": "any", "return": "number"},
    "probes": {"step": "number", "values": "arrays"},
    # A committed reference's summary of its probes (btbench.report: vf_distance_tables).
    "vf_distance": {"step": "number", "layout": "number", "distance": "number"},
}


@dataclass(frozen=True)
class Run:
    configuration: str
    method: str
    given: tuple[str, ...]
    seed: int
    tables: Mapping[str, pd.DataFrame] = field(repr=False, compare=False)  # read by the report
    algorithm: str = "ppo"
    params: dict = field(default_factory=dict)
    tier: str = ""

    @property
    def is_reference(self) -> bool:
        """The monolithic policy the VF distance is measured to (one per algorithm)."""
        return self.method == "single" and not self.given

    def table(self, name: str) -> pd.DataFrame:
        """A table of the run, as the report read it (callers must not modify it)."""
        return self.tables[name]


def _reference(runs: list[Run]) -> dict[tuple[str, str, int], np.ndarray]:
    """Final probe values of the monolithic policy (pi_E) per algorithm, tier and seed."""
    out = {}
    for run in runs:
        if run.is_reference and "probes" in run.tables:
            probes = run.table("probes")
            out[run.algorithm, run.tier, run.seed] = np.asarray(probes["values"].iloc[-1])
    return out


def layout_tables(runs: list[Run], layouts: int) -> dict[int, pd.DataFrame]:
    """Index in `runs` -> (step, layout, distance): the run's value-function distance to single
    (of its algorithm, tier and seed; its final values) per example layout at each checkpoint;
    a run's stored `vf_distance` table where it has no probes (a committed reference keeps
    these summaries, not the raw probe values)."""
    reference = _reference(runs)
    out = {}
    for i, run in enumerate(runs):
        if run.is_reference:
            continue
        if "vf_distance" in run.tables and "probes" not in run.tables:
            out[i] = run.table("vf_distance")
            continue
        key = (run.algorithm, run.tier, run.seed)
        if key not in reference:
            continue
        rows = [
            {"step": step, "layout": k, "distance": d}
            for step, values in run.table("probes")[["step", "values"]].itertuples(index=False)
            for k, d in enumerate(layout_distances(np.asarray(values), reference[key], layouts))
        ]
        out[i] = pd.DataFrame(rows, columns=["step", "layout", "distance"])
    return out


def distances(runs: list[Run], layouts: int) -> pd.DataFrame:
    """Value-function distance to single at each checkpoint, per configuration and seed."""
    rows = []
    for i, table in layout_tables(runs, layouts).items():
        run = runs[i]
        for step, part in table.groupby("step", sort=True):
            mean, lo, hi = layout_ci(part.sort_values("layout")["distance"].to_numpy())
            rows.append(
                {
                    "configuration": run.configuration,
                    "seed": run.seed,
                    "step": step,
                    "mean": mean,
                    "low": lo,
                    "high": hi,
                }
            )
    return pd.DataFrame(rows, columns=["configuration", "seed", "step", "mean", "low", "high"])


@dataclass(frozen=True)
class Estimate:
    """What one cell of a results table shows: a mean with its 95% interval (`low`, `high`)
    or with its spread (`std`)."""

    mean: float
    low: float | None = None
    high: float | None = None
    std: float | None = None


@dataclass(frozen=True)
class TableRow:
    """One configuration's row of a task's Table II (None: the cell is n/a)."""

    configuration: str
    success: Estimate  # % per seed: mean over seeds, bootstrap CI across seeds
    iqm_success: float
    reward: Estimate | None  # mean ± std over all evaluation episodes of all seeds
    success_duration: Estimate | None  # in the paper's steps
    failure_duration: Estimate | None
    vf_distance: Estimate | None  # final, per seed: mean over seeds with a CI
    better_exit: Estimate | None  # % of the episodes that left the pen, mean over seeds
    seeds: int
    published: dict | None  # the paper's row under this configuration (its strings)


@dataclass(frozen=True)
class EtaGroup:
    """Cooperative-critic's points against eta for one algorithm and tier, with the mean of
    local and vf-chained of the same algorithm and tier (per metric) as reference levels."""

    algorithm: str
    tier: str
    label: str  # ", tier T" where several tiers are shown, else ""
    points: list[tuple[float, dict[str, np.ndarray]]]  # (eta, metric -> per-seed values)
    levels: dict[str, dict[str, float]]  # method -> metric -> mean over seeds


@dataclass(frozen=True)
class EnvResults:
    """Everything a report or the paper shows of a learned task, computed once."""

    task: str
    runs: list[Run]
    configs: list[str]
    rows: list[TableRow]
    exits: bool  # whether the task records the exit choice (pushbox-gates)
    vf: pd.DataFrame  # distances(): configuration, seed, step, mean, low, high
    contrasts: list[contrasts.Row]
    eta: list[EtaGroup]
    step_scale: float  # the paper's steps per decision of the task


def env_results(
    task: str,
    runs: list[Run],
    layouts: int,
    paper: dict | None = None,
    rules: tuple[str, ...] = (),
    named: list[tuple[str, str]] | None = None,
    step_scale: float = 1.0,
) -> EnvResults:
    """The task's tables (rows of Table II, contrasts, eta points) from its runs."""
    configs = list(dict.fromkeys(r.configuration for r in runs))
    vf = distances(runs, layouts)
    exits = all({"exit", "better_exit"} <= set(r.table("episodes").columns) for r in runs)
    return EnvResults(
        task=task,
        runs=runs,
        configs=configs,
        rows=table_rows(runs, configs, vf, paper or {}, exits, step_scale),
        exits=exits,
        vf=vf,
        contrasts=contrasts.rows(_contrast_configs(runs), rules, named or []),
        eta=eta_groups(runs),
        step_scale=step_scale,
    )


def table_rows(
    runs: list[Run],
    configs: list[str],
    vf: pd.DataFrame,
    paper: dict,
    exits: bool,
    step_scale: float,
) -> list[TableRow]:
    """Table II's row per configuration; the published row under each configuration whose
    name starts with a key of `paper`."""
    final_vf = vf.sort_values("step").groupby(["configuration", "seed"]).last().reset_index()
    out = []
    for config in configs:
        chosen = [r for r in runs if r.configuration == config]
        episodes = pd.concat([r.table("episodes") for r in chosen], ignore_index=True)
        per_seed = np.array([r.table("episodes")["success"].mean() for r in chosen]) * 100
        dist = final_vf[final_vf["configuration"] == config]["mean"].to_numpy()
        out.append(
            TableRow(
                configuration=config,
                success=ci(per_seed),
                iqm_success=float(iqm(per_seed)),
                reward=_spread(episodes["accumulated_reward"]),
                success_duration=_spread(episodes[episodes["success"]]["length"] * step_scale),
                failure_duration=_spread(episodes[episodes["failure"]]["length"] * step_scale),
                vf_distance=ci(dist) if dist.size else None,
                better_exit=ci(exit_rates(chosen)) if exits else None,
                seeds=len(chosen),
                published=next((v for k, v in paper.items() if config.startswith(k)), None),
            )
        )
    return out


def ci(values: np.ndarray) -> Estimate | None:
    """Mean and bootstrap CI of the finite values (None if there are none)."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if not values.size:
        return None
    lo, hi = bootstrap_ci(values)
    return Estimate(float(values.mean()), float(lo), float(hi))


def _spread(values: pd.Series) -> Estimate | None:
    if values.empty:
        return None
    return Estimate(float(values.mean()), std=float(values.std(ddof=0)))


def pm_text(value: Estimate | None) -> str:
    """`mean ± std` of a cell (n/a for none)."""
    return "n/a" if value is None else f"{value.mean:.2f} ± {value.std:.2f}"


def ci_text(value: Estimate | None, digits: int = 2) -> str:
    """`mean [low, high]` of a cell (n/a for none)."""
    if value is None:
        return "n/a"
    return f"{value.mean:.{digits}f} [{value.low:.{digits}f}, {value.high:.{digits}f}]"


def table2_markdown(results: EnvResults) -> list[str]:
    """Table II as Markdown lines, with the note that says what each column is."""
    exits = results.exits
    lines = [
        "| configuration | success rate % [95% CI] | IQM success % | accumulated reward | "
        "success duration | failure duration | VF distance to single [95% CI] | "
        + ("better exit % [95% CI] | " if exits else "")
        + "seeds |",
        "|---|---|---|---|---|---|---|---|" + ("---|" if exits else ""),
    ]
    for row in results.rows:
        lines.append(
            f"| {markdown(row.configuration)} | {ci_text(row.success)} "
            f"| {row.iqm_success:.2f} "
            f"| {pm_text(row.reward)} "
            f"| {pm_text(row.success_duration)} "
            f"| {pm_text(row.failure_duration)} | {ci_text(row.vf_distance, 3)} "
            + (f"| {ci_text(row.better_exit)} " if exits else "")
            + f"| {row.seeds} |"
        )
        published = row.published
        if published:
            lines.append(
                f"| (paper) | {published['success_rate']} | | {published['accumulated_reward']} "
                f"| {published['success_duration']} | {published['failure_duration']} | | |"
            )
    return lines + ["", table2_note(results), ""]


def table2_note(results: EnvResults) -> str:
    """What Table II's columns are (plain text; the Markdown and LaTeX renderings escape it)."""
    step_scale = results.step_scale
    return (
        "Accumulated reward and durations: mean ± std over all evaluation episodes of all seeds;"
        " success rate: mean over seeds with a bootstrap CI across seeds; VF distance: mean"
        " abs(V_config - V_single) over the probe states at the end of training, single of the"
        " same algorithm (PPO or SAC)"
        + (
            "; better exit: share of the episodes that left the pen by the exit on the far side"
            " of the box from the goal, mean over seeds."
            if results.exits
            else "."
        )
        + (
            f" Durations in the paper's steps (ML-Agents' 50 Hz steps): {step_scale:g} to one"
            " decision of this task."
            if step_scale != 1.0
            else ""
        )
    )


def section(
    task: str,
    runs: list[Run],
    layouts: int,
    figures: Path,
    paper: dict | None = None,
    rules: tuple[str, ...] = (),
    named: list[tuple[str, str]] | None = None,
    calibration_seeds: set[int] | None = None,
    step_scale: float = 1.0,
) -> tuple[list[str], list[Path]]:
    """Markdown lines of the task's Table II (with the published row under each configuration
    whose name starts with a key of `paper`), its rows' identities, its contrasts (`rules`
    of the task, `named` pairs of the suites) and the figures drawn for it; durations in the
    paper's steps, `step_scale` to one of the task's."""
    results = env_results(task, runs, layouts, paper, rules, named, step_scale)
    lines = table2_markdown(results)
    lines += identities(runs, calibration_seeds or set())
    lines += contrast_markdown(results.contrasts)
    lines += eta_markdown(results.eta)
    return lines, draw(results, figures)


def draw(results: EnvResults, figures: Path, suffix: str = ".png") -> list[Path]:
    """The task's figures under `figures` (format from `suffix`): training reward (Figures
    8-9), success, VF distance (Figure 10), the contrasts' forest plot, the eta figure."""
    task, runs, configs = results.task, results.runs, results.configs
    name = slug(task)
    drawn = [
        _training_figure(task, runs, configs, figures / f"{name}_training{suffix}"),
        _success_figure(task, runs, configs, figures / f"{name}_success{suffix}"),
    ]
    if not results.vf.empty:
        drawn.append(_vf_figure(task, results.vf, figures / f"{name}_vf_distance{suffix}"))
    if any(r.contrast is not None for r in results.contrasts):
        drawn.append(_forest_figure(task, results.contrasts, figures / f"{name}_contrasts{suffix}"))
    if results.eta:
        drawn.append(_eta_figure(task, results.eta, figures / f"{name}_eta{suffix}"))
    return drawn


def env_steps(run: Run) -> float | None:
    """A run's total env steps per seed: recorded (`env_steps`), or for runs from before it was
    recorded the step of the last value probe (the total when the checkpoints divide it)."""
    metrics = run.tables.get("metrics")
    if metrics is None or metrics.empty:
        return None
    for column in ("env_steps", "steps"):
        if column in metrics.columns and np.isfinite(float(metrics[column].iloc[0])):
            return float(metrics[column].iloc[0])
    return None


def identities(runs: list[Run], calibration_seeds: set[int]) -> list[str]:
    """What each row ran: method, parameters, given controllers, algorithm, tier, seeds and
    total env steps per seed; a warning where a shown seed was used for calibration."""
    lines = [
        "| configuration | method | parameters | given | algorithm | tier | seeds | "
        "env steps per seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    warned = []
    for config in dict.fromkeys(r.configuration for r in runs):
        chosen = [r for r in runs if r.configuration == config]
        first = chosen[0]
        params = ", ".join(f"{k}={v}" for k, v in sorted(first.params.items())) or "defaults"
        seeds = sorted(r.seed for r in chosen)
        steps = {env_steps(r) for r in chosen} - {None}
        shown = ", ".join(f"{s:,.0f}" for s in sorted(steps)) or "n/a"
        lines.append(
            f"| {markdown(config)} | {markdown(first.method)} | {markdown(params)} "
            f"| {markdown(', '.join(first.given) or 'none')} | {markdown(first.algorithm)} "
            f"| {markdown(first.tier)} | {seed_list(seeds)} | {shown} |"
        )
        warned += [s for s in seeds if s in calibration_seeds]
    lines.append("")
    if warned:
        lines += [
            f"Warning: seeds {seed_list(sorted(set(warned)))} of these rows are calibration "
            "seeds of their suite (used while tuning the scene or the settings): their results "
            "are not held out.",
            "",
        ]
    return lines


def seed_list(seeds: list[int]) -> str:
    """0-9 for a run of consecutive seeds, else the list."""
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))


def _contrast_configs(runs: list[Run]) -> list[contrasts.Config]:
    out = []
    for config in dict.fromkeys(r.configuration for r in runs):
        chosen = [r for r in runs if r.configuration == config]
        first = chosen[0]
        steps = [s for s in (env_steps(r) for r in chosen) if s is not None]
        out.append(
            contrasts.Config(
                label=config,
                method=first.method,
                given=first.given,
                algorithm=first.algorithm,
                tier=first.tier,
                episodes={r.seed: r.table("episodes") for r in chosen},
                env_steps=float(np.mean(steps)) if steps else None,
            )
        )
    return out


def contrast_section(
    task: str, runs: list[Run], rules: tuple[str, ...], named: list, path: Path
) -> tuple[list[str], Path | None]:
    """The contrasts table (A - B with the paired 95% interval, probability of improvement,
    p-value, verdict and the budget check) and its forest plot."""
    found = contrasts.rows(_contrast_configs(runs), rules, named)
    return contrast_markdown(found), _forest_figure(task, found, path) if found else None


def contrast_markdown(found: list[contrasts.Row]) -> list[str]:
    """The contrasts as Markdown: the table and the note on its statistics (none if empty)."""
    if not found:
        return []
    table = contrast_table(found)
    flagged = any(row.unequal for row in found)
    return ["Contrasts (A - B, paired by seed and by evaluation layout):", "", *table, ""] + [
        contrast_note(flagged),
        "",
    ]


def contrast_note(flagged: bool) -> str:
    """How the contrasts were computed (plain text); `flagged`: a pair's budgets differ."""
    return (
        "Each seed's difference is its mean over the evaluation layouts both ran (episode k "
        "starts from the same layout under every configuration); the interval is the BCa "
        "bootstrap over seeds of their mean, p the two-sided sign-flip test over seeds, "
        "P(A > B) the probability that a seed of A scores above a seed of B (normalised "
        "Mann-Whitney U). With one seed the episodes are the unit (McNemar's exact test for "
        "success): a statement about that seed only. Verdict at 95%: better or worse where the "
        "interval excludes 0 and p < 0.05 (with 5 seeds or fewer p cannot be below 0.0625), "
        'else no detectable difference. "best METHOD" is chosen on these runs (favouring B).'
        + (
            " **Unequal**: the two trained on totals more than "
            f"{contrasts.BUDGET_TOLERANCE:.0%} apart, so the contrast also measures the extra "
            "experience."
            if flagged
            else ""
        )
    )


def contrast_table(found: list[contrasts.Row]) -> list[str]:
    """The contrasts as Markdown table lines; a budget gap over the tolerance is in bold."""
    lines = [
        "| A | B | metric | A | B | A - B [95% CI] | P(A > B) | p | verdict | pairs "
        "| env steps A / B |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in found:
        c = row.contrast
        budget = "n/a" if row.budget_gap is None else f"{row.budget_gap * 100:.1f}% apart"
        if row.unequal:
            budget = f"**unequal: {budget}**"
        if c is None:
            cells = "n/a | n/a | n/a | n/a | no common seed | 0"
        else:
            cells = (
                f"{c.difference:+.3g} [{c.low:+.3g}, {c.high:+.3g}] | {c.improvement:.2f} "
                f"| {c.p:.3g} | {c.verdict} | {c.pairs} {c.unit}"
            )
        lines.append(
            f"| {markdown(row.a)} | {markdown(row.b)} | {row.metric} | {row.mean_a:.3g} "
            f"| {row.mean_b:.3g} | {cells} | {budget} |"
        )
    return lines


def _forest_figure(task: str, found: list, path: Path) -> Path | None:
    """The contrasts as a forest plot: each A - B with its interval, one panel per metric."""
    shown = [r for r in found if r.contrast is not None]
    if not shown:
        return None
    names = [m for _, m, _ in contrasts.METRICS]
    with sns.axes_style("whitegrid"):
        labels = list(dict.fromkeys(f"{r.a} - {r.b}" for r in shown))
        fig, axes = plt.subplots(
            1, len(names), figsize=(11, 1.2 + 0.42 * len(labels)), sharey=True, squeeze=False
        )
        colours = sns.color_palette("deep", 8)
        palette = {
            "better": colours[2],  # green
            "worse": colours[3],  # red
            "no detectable difference": colours[7],  # grey
        }
        for ax, name in zip(axes[0], names, strict=True):
            for r in (r for r in shown if r.metric == name):
                y = labels.index(f"{r.a} - {r.b}")
                c = r.contrast
                ax.errorbar(
                    c.difference,
                    y,
                    xerr=[[c.difference - c.low], [c.high - c.difference]],
                    fmt="o",
                    capsize=3,
                    color=palette[c.verdict],
                )
            ax.axvline(0.0, color="black", linewidth=0.8)
            ax.set_xlabel(mpl(f"A - B, {name} (95% CI)"))
        axes[0][0].set_yticks(range(len(labels)))
        axes[0][0].set_yticklabels([mpl(label) for label in labels], fontsize=7)
        axes[0][0].invert_yaxis()
        handles = [plt.Line2D([], [], marker="o", linestyle="", color=c) for c in palette.values()]
        fig.legend(handles, list(palette), fontsize=7, loc="lower center", ncol=3)
        fig.suptitle(mpl(f"{task}: contrasts"), fontsize=9)
        fig.tight_layout(rect=(0, 0.08, 1, 1))
    return _save(fig, path)


def exit_rates(runs: list[Run]) -> np.ndarray:
    """Per seed: % of the episodes that left the pen whose exit was the better one."""
    rates = []
    for run in runs:
        episodes = run.table("episodes")
        left = episodes[episodes["exit"] != "none"]
        rates.append(left["better_exit"].mean() * 100 if len(left) else np.nan)
    return np.array(rates)


def _per_seed(runs: list[Run]) -> dict[str, np.ndarray]:
    episodes = [run.table("episodes") for run in runs]
    return {
        "success": np.array([e["success"].mean() * 100 for e in episodes]),
        "reward": np.array([e["accumulated_reward"].mean() for e in episodes]),
    }


def eta_groups(runs: list[Run]) -> list[EtaGroup]:
    """Cooperative-critic's points against eta per algorithm and tier (none unless at least
    two etas ran), with local and vf-chained (no given controllers) as levels."""
    swept = [r for r in runs if r.method == "cooperative-critic" and _is_eta(r.params.get("eta"))]
    etas = sorted({r.params["eta"] for r in swept})
    if len(etas) < 2:
        return []
    keys = sorted({(r.algorithm, r.tier) for r in swept})
    several_tiers = len({tier for _, tier in keys}) > 1
    groups = []
    for algorithm, tier in keys:
        same = [r for r in runs if r.algorithm == algorithm and r.tier == tier]
        points = []
        for eta in etas:
            chosen = [
                r for r in swept if (r.algorithm, r.tier, r.params["eta"]) == (algorithm, tier, eta)
            ]
            if chosen:
                points.append((eta, _per_seed(chosen)))
        levels = {}
        for method in ("local", "vf-chained"):
            ref = [r for r in same if r.method == method and not r.given]
            if ref:
                levels[method] = {k: float(v.mean()) for k, v in _per_seed(ref).items()}
        label = f", tier {tier}" if several_tiers else ""
        groups.append(EtaGroup(algorithm, tier, label, points, levels))
    return groups


def eta_markdown(groups: list[EtaGroup]) -> list[str]:
    if not groups:
        return []
    lines = ["Cooperative-critic against eta (mean over seeds [95% CI]):", ""]
    for group in groups:
        lines.append(
            f"- {markdown(group.algorithm.upper() + group.label)}: "
            + "; ".join(
                f"eta={eta:g}: success {ci_text(ci(v['success']))} %, "
                f"reward {ci_text(ci(v['reward']))}"
                for eta, v in group.points
            )
        )
    return lines + [""]


def _eta_figure(task: str, groups: list[EtaGroup], path: Path) -> Path:
    """Cooperative-critic's success rate and accumulated reward against eta (means over seeds
    with 95% CIs), local and vf-chained of the same algorithm (and tier) as reference lines."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for group in groups:
        which = f"{group.algorithm}{group.label}"
        for k, key in enumerate(("success", "reward")):
            x = np.array([eta for eta, _ in group.points])
            mean = np.array([v[key].mean() for _, v in group.points])
            cis = np.array([bootstrap_ci(v[key]) for _, v in group.points])
            axes[k].errorbar(
                x,
                mean,
                yerr=[mean - cis[:, 0], cis[:, 1] - mean],
                marker="o",
                capsize=3,
                label=mpl(f"cooperative-critic ({which})"),
            )
            for method, style in (("local", ":"), ("vf-chained", "--")):
                if method in group.levels:
                    axes[k].axhline(
                        group.levels[method][key],
                        linestyle=style,
                        color="gray",
                        label=mpl(f"{method} ({which})"),
                    )
    for ax, label in zip(axes, ("success rate %", "accumulated reward"), strict=True):
        ax.set_xlabel("eta (weight of the own critic)")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=6)
    fig.suptitle(mpl(f"{task}: cooperative-critic eta sensitivity"))
    fig.tight_layout()
    return _save(fig, path)


def _is_eta(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value)


def _seed_curves(runs: list[Run], bins: int = 30) -> pd.DataFrame:
    """Each run's training reward per (stage, region), binned on shared step bins: columns
    seed, stage, region, step (bin centre), return (mean over the bin's region episodes; a
    committed reference's curves are already binned, each row weighted by its `episodes`)."""
    curves = pd.concat([r.table("curves").assign(seed=r.seed) for r in runs], ignore_index=True)
    if curves.empty:
        return pd.DataFrame(columns=["seed", "stage", "region", "step", "return"])
    edges = np.linspace(curves["step"].min(), curves["step"].max() + 1, bins + 1)
    centres = (edges[:-1] + edges[1:]) / 2
    curves["step"] = centres[np.clip(np.digitize(curves["step"], edges) - 1, 0, bins - 1)]
    weight = curves["episodes"] if "episodes" in curves else pd.Series(1.0, index=curves.index)
    curves = curves.assign(weighted=curves["return"] * weight, weight=weight)
    keys = ["seed", "stage", "region", "step"]
    sums = curves.groupby(keys, as_index=False)[["weighted", "weight"]].sum()
    return sums.assign(**{"return": sums["weighted"] / sums["weight"]})[[*keys, "return"]]


def _seed_lines(ax: plt.Axes, part: pd.DataFrame, y: str, colour, label: str) -> None:
    """A thin line per seed of `y` against step, and the mean over seeds with its 95% band
    (the tables' BCa bootstrap over seeds, seeded: the same runs draw the same figure)."""
    for _, one in part.groupby("seed"):
        ax.plot(one["step"], one[y], color=colour, alpha=0.25, lw=0.7)
    steps, means, lows, highs = [], [], [], []
    for step, at in part.groupby("step", sort=True):
        values = at[y].to_numpy(dtype=float)
        values = values[np.isfinite(values)]
        if values.size:
            low, high = bootstrap_ci(values, reps=999)
            steps.append(step)
            means.append(values.mean())
            lows.append(low)
            highs.append(high)
    ax.plot(steps, means, color=colour, lw=1.5, label=mpl(label))
    ax.fill_between(steps, lows, highs, color=colour, alpha=0.2, lw=0)


def _training_figure(task: str, runs: list[Run], configs: list[str], path: Path) -> Path:
    """Figures 8-9: episode reward of each sub-behaviour against the total env steps of a
    seed: a thin line per seed, the mean over seeds with its 95% band."""
    cols = min(len(configs), 4)
    rows = -(-len(configs) // cols)
    with sns.axes_style("whitegrid"):
        fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False)
        for ax in axes.ravel()[len(configs) :]:
            ax.set_visible(False)
        for ax, config in zip(axes.ravel(), configs, strict=False):
            binned = _seed_curves([r for r in runs if r.configuration == config])
            groups = list(binned.groupby(["stage", "region"], sort=True))
            colours = sns.color_palette("deep", max(len(groups), 1))
            for ((stage, region), part), colour in zip(groups, colours, strict=False):
                _seed_lines(ax, part, "return", colour, f"{region} (stage {stage})")
            ax.set_title(mpl(config), fontsize=8)
            ax.set_xlabel("env steps (total, per seed)", fontsize=7)
            ax.set_ylabel("episode reward", fontsize=7)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=6)
            ax.tick_params(labelsize=6)
        fig.suptitle(
            mpl(f"{task}: training reward per sub-behaviour (lines: seeds; band: 95% CI)"),
            fontsize=9,
        )
        fig.tight_layout()
    return _save(fig, path)


def _vf_figure(task: str, vf: pd.DataFrame, path: Path) -> Path:
    """Figure 10: value-function distance to single over training: a thin line per seed, the
    mean over seeds with its 95% band."""
    groups = list(vf.groupby("configuration", sort=False))
    colours = sns.color_palette("tab10" if len(groups) <= 10 else "tab20", len(groups))
    with sns.axes_style("whitegrid"):
        fig, ax = plt.subplots(figsize=(7.5, 3.4))
        for (config, part), colour in zip(groups, colours, strict=True):
            _seed_lines(ax, part, "mean", colour, config)
        ax.set_xlabel("env steps (total, per seed)")
        ax.set_ylabel("mean abs(V - V_single)")
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))  # off the curves
        ax.set_title(mpl(f"{task}: value-function distance to single"), fontsize=9)
        fig.tight_layout()
    return _save(fig, path)


def _success_figure(task: str, runs: list[Run], configs: list[str], path: Path) -> Path:
    """Success rate and success duration per configuration: a bar at the mean over seeds with
    its 95% CI, and every seed's own value as a point over it."""
    rows = []
    for run in runs:
        episodes = run.table("episodes")
        won = episodes[episodes["success"]]
        rows.append(
            {
                "configuration": mpl(run.configuration),
                "success rate %": episodes["success"].mean() * 100,
                "success duration": won["length"].mean() if len(won) else np.nan,
            }
        )
    frame = pd.DataFrame(rows)
    order = [mpl(c) for c in configs]
    with sns.axes_style("whitegrid"):
        # Horizontal bars, one row per configuration under its full name: readable at any count.
        fig, axes = plt.subplots(1, 2, figsize=(10, 1.0 + 0.38 * len(configs)), sharey=True)
        for ax, column in zip(axes, ("success rate %", "success duration"), strict=True):
            data = frame.dropna(subset=[column])
            if data.empty:
                ax.set_xlabel(column + " (none)")
                continue
            sns.barplot(
                data=data,
                x=column,
                y="configuration",
                order=order,
                ax=ax,
                errorbar=("ci", 95),
                seed=0,  # its bootstrap: the same runs draw the same figure
                capsize=0.2,
                color=sns.color_palette("pastel")[0],
            )
            # Every seed as a point over its bar, jittered by a seeded generator (the same
            # runs draw the same figure; seaborn's stripplot draws from the global state).
            jitter = np.random.default_rng(0)
            rows_at = data["configuration"].map({name: i for i, name in enumerate(order)})
            ax.scatter(
                data[column],
                rows_at + jitter.uniform(-0.15, 0.15, len(data)),
                color="black",
                s=9,
                zorder=3,
            )
            ax.set_xlabel(column)
            ax.set_ylabel("")
            ax.tick_params(axis="y", labelsize=7)
        fig.suptitle(
            mpl(
                f"{task}: success rate and success duration (bars: mean over seeds with 95% CI;"
                " points: seeds)"
            ),
            fontsize=9,
        )
        fig.tight_layout()
    return _save(fig, path)


def performance_profiles(scores: dict[str, list[np.ndarray]], path: Path) -> Path:
    """rliable's performance profiles across tasks: for each configuration name, the fraction
    of runs whose success rate exceeds tau (tasks weighted alike), with a 95% stratified
    bootstrap band over each task's runs."""
    taus = np.linspace(0.0, 1.0, 51)
    colours = sns.color_palette("tab10" if len(scores) <= 10 else "tab20", len(scores))
    with sns.axes_style("whitegrid"):
        fig, ax = plt.subplots(figsize=(7.5, 3.6))
        for (name, per_task), colour in zip(scores.items(), colours, strict=True):
            curve = performance_profile(per_task, taus)
            low, high = stratified_bootstrap_ci(per_task, lambda s: performance_profile(s, taus))
            tasks = f"{len(per_task)} task{'s' if len(per_task) > 1 else ''}"
            ax.plot(taus * 100, curve, color=colour, label=mpl(f"{name} ({tasks})"))
            ax.fill_between(taus * 100, low, high, color=colour, alpha=0.2)
        ax.set_xlabel("success rate % (tau)")
        ax.set_ylabel("fraction of runs above tau")
        ax.legend(fontsize=6, loc="center left", bbox_to_anchor=(1.01, 0.5))
        ax.set_title(
            "Performance profiles across tasks (95% stratified bootstrap band)", fontsize=9
        )
        fig.tight_layout()
    return _save(fig, path)


SCENE_SCRIPT = """
import sys, gymnasium as gym, matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import btbench.tasks
from btbench import registry
for name, out in zip(sys.argv[1::2], sys.argv[2::2]):
    try:
        task = registry.task(name)
        env = gym.make(task.env_id, render_mode="rgb_array", **task.env_kwargs)
        env.reset(seed=0)
        plt.imsave(out, env.render())
        env.close()
    except Exception as exc:
        print(f"{name}: {type(exc).__name__}: {exc}".replace("\\n", " "), file=sys.stderr)
"""


def scene(task: str, path: Path) -> tuple[Path | None, str]:
    """Figure 6: a picture of the scene, where offscreen rendering works; else why not."""
    return scenes({task: path})[task]


def scenes(paths: dict[str, Path]) -> dict[str, tuple[Path | None, str]]:
    """Pictures of the scenes of several tasks (task -> where), rendered in one child process
    (one interpreter start for all); per task its picture or why there is none.

    Rendered in a child process: MuJoCo picks its GL backend at import, and a failed GL start
    must not take the report down. The child runs isolated (`python -I`: neither the working
    directory nor PYTHON* variables reach its imports) in an empty folder of its own; each
    picture is written to its path (whose folder must exist) through `safe_write`."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out: dict[str, tuple[Path | None, str]] = {}
    with tempfile.TemporaryDirectory(prefix="btbench-scene-") as here:
        pictures = {task: Path(here) / f"scene-{k}.png" for k, task in enumerate(paths)}
        argv = [str(x) for task, picture in pictures.items() for x in (task, picture)]
        try:
            result = subprocess.run(
                [sys.executable, "-I", "-c", SCENE_SCRIPT, *argv],
                cwd=here,
                capture_output=True,
                text=True,
                env=env,
                timeout=120 * max(len(paths), 1),
            )
            errors = result.stderr.strip().splitlines() or ["unknown error"]
        except (OSError, subprocess.TimeoutExpired) as exc:
            errors = [str(exc)]
        for task, picture in pictures.items():
            if picture.is_file():
                safe_write.write_bytes(paths[task], picture.read_bytes())
                out[task] = paths[task], ""
                continue
            mine = [e for e in errors if e.startswith(f"{task}: ")] or errors[-1:]
            why = mine[-1].removeprefix(f"{task}: ")[:160]
            out[task] = None, f"scene picture skipped: offscreen rendering failed ({why})"
    return out


def _save(fig: plt.Figure, path: Path) -> Path:
    return safe_write.save_figure(fig, path, dpi=140)
