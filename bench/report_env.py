"""Report section of a learned (env) task: the paper's Table II with CIs across seeds, and
Figures 6 (scene), 8-9 (training reward per sub-behaviour) and 10 (value-function distance)."""

from __future__ import annotations

import itertools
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

from btbench import safe_write  # noqa: E402
from btbench.escape import markdown, mpl  # noqa: E402
from btbench.metrics import bootstrap_ci, iqm, probe_distance  # noqa: E402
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


def _pm(values: pd.Series) -> str:
    if values.empty:
        return "n/a"
    return f"{values.mean():.2f} ± {values.std(ddof=0):.2f}"


def _reference(runs: list[Run]) -> dict[tuple[str, str, int], np.ndarray]:
    """Final probe values of the monolithic policy (pi_E) per algorithm, tier and seed."""
    out = {}
    for run in runs:
        if run.is_reference:
            probes = run.table("probes")
            out[run.algorithm, run.tier, run.seed] = np.asarray(probes["values"].iloc[-1])
    return out


def distances(runs: list[Run], layouts: int) -> pd.DataFrame:
    """Value-function distance to single at each checkpoint, per configuration and seed."""
    reference = _reference(runs)
    rows = []
    for run in runs:
        key = (run.algorithm, run.tier, run.seed)
        if key not in reference or run.is_reference:
            continue
        for step, values in run.table("probes")[["step", "values"]].itertuples(index=False):
            mean, lo, hi = probe_distance(np.asarray(values), reference[key], layouts)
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


def section(
    task: str, runs: list[Run], layouts: int, figures: Path, paper: dict | None = None
) -> tuple[list[str], list[Path]]:
    """Markdown lines of the task's Table II (with the published row under each configuration
    whose name starts with a key of `paper`) and the figures drawn for it."""
    configs = list(dict.fromkeys(r.configuration for r in runs))
    vf = distances(runs, layouts)
    final_vf = vf.sort_values("step").groupby(["configuration", "seed"]).last().reset_index()
    exits = all({"exit", "better_exit"} <= set(r.table("episodes").columns) for r in runs)
    lines = [
        "| configuration | success rate % [95% CI] | IQM success % | accumulated reward | "
        "success duration | failure duration | VF distance to single [95% CI] | "
        + ("better exit % [95% CI] | " if exits else "")
        + "seeds |",
        "|---|---|---|---|---|---|---|---|" + ("---|" if exits else ""),
    ]
    for config in configs:
        chosen = [r for r in runs if r.configuration == config]
        episodes = pd.concat([r.table("episodes") for r in chosen], ignore_index=True)
        per_seed = np.array([r.table("episodes")["success"].mean() for r in chosen]) * 100
        lo, hi = bootstrap_ci(per_seed)
        dist = final_vf[final_vf["configuration"] == config]["mean"].to_numpy()
        if dist.size:
            dlo, dhi = bootstrap_ci(dist)
            vf_text = f"{dist.mean():.3f} [{dlo:.3f}, {dhi:.3f}]"
        else:
            vf_text = "n/a"
        lines.append(
            f"| {markdown(config)} | {per_seed.mean():.2f} [{lo:.2f}, {hi:.2f}] "
            f"| {iqm(per_seed):.2f} "
            f"| {_pm(episodes['accumulated_reward'])} "
            f"| {_pm(episodes[episodes['success']]['length'])} "
            f"| {_pm(episodes[episodes['failure']]['length'])} | {vf_text} "
            + (f"| {_ci_text(exit_rates(chosen))} " if exits else "")
            + f"| {len(chosen)} |"
        )
        published = next((v for k, v in (paper or {}).items() if config.startswith(k)), None)
        if published:
            lines.append(
                f"| (paper) | {published['success_rate']} | | {published['accumulated_reward']} "
                f"| {published['success_duration']} | {published['failure_duration']} | | |"
            )
    lines += [
        "",
        "Accumulated reward and durations: mean ± std over all evaluation episodes of all seeds;"
        " success rate: mean over seeds with a bootstrap CI across seeds; VF distance: mean"
        " abs(V_config - V_single) over the probe states at the end of training, single of the"
        " same algorithm (PPO or SAC)"
        + (
            "; better exit: share of the episodes that left the pen by the exit on the far side"
            " of the box from the goal, mean over seeds."
            if exits
            else "."
        ),
        "",
    ]
    sweep_lines, eta_figure = eta_sensitivity(task, runs, figures / f"{slug(task)}_eta.png")
    lines += sweep_lines
    drawn = [
        _training_figure(task, runs, configs, figures / f"{slug(task)}_training.png"),
        _success_figure(task, runs, configs, figures / f"{slug(task)}_success.png"),
    ]
    if not vf.empty:
        drawn.append(_vf_figure(task, vf, figures / f"{slug(task)}_vf_distance.png"))
    if eta_figure is not None:
        drawn.append(eta_figure)
    return lines, drawn


def exit_rates(runs: list[Run]) -> np.ndarray:
    """Per seed: % of the episodes that left the pen whose exit was the better one."""
    rates = []
    for run in runs:
        episodes = run.table("episodes")
        left = episodes[episodes["exit"] != "none"]
        rates.append(left["better_exit"].mean() * 100 if len(left) else np.nan)
    return np.array(rates)


def _ci_text(values: np.ndarray) -> str:
    values = values[np.isfinite(values)]
    if not values.size:
        return "n/a"
    lo, hi = bootstrap_ci(values)
    return f"{values.mean():.2f} [{lo:.2f}, {hi:.2f}]"


def _per_seed(runs: list[Run]) -> dict[str, np.ndarray]:
    episodes = [run.table("episodes") for run in runs]
    return {
        "success": np.array([e["success"].mean() * 100 for e in episodes]),
        "reward": np.array([e["accumulated_reward"].mean() for e in episodes]),
    }


def eta_sensitivity(task: str, runs: list[Run], path: Path) -> tuple[list[str], Path | None]:
    """Cooperative-critic's success rate and accumulated reward against eta (means over seeds
    with 95% CIs), local and vf-chained of the same algorithm (and tier) as reference lines."""
    swept = [r for r in runs if r.method == "cooperative-critic" and _is_eta(r.params.get("eta"))]
    etas = sorted({r.params["eta"] for r in swept})
    if len(etas) < 2:
        return [], None
    groups = sorted({(r.algorithm, r.tier) for r in swept})
    several_tiers = len({tier for _, tier in groups}) > 1
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    lines = ["Cooperative-critic against eta (mean over seeds [95% CI]):", ""]
    for algorithm, tier in groups:
        which = f", tier {tier}" if several_tiers else ""
        same = [r for r in runs if r.algorithm == algorithm and r.tier == tier]
        points = []
        for eta in etas:
            key = (algorithm, tier, eta)
            chosen = [r for r in swept if (r.algorithm, r.tier, r.params["eta"]) == key]
            if chosen:
                points.append((eta, _per_seed(chosen)))
        lines.append(
            f"- {markdown(algorithm.upper() + which)}: "
            + "; ".join(
                f"eta={eta:g}: success {_ci_text(v['success'])} %, reward {_ci_text(v['reward'])}"
                for eta, v in points
            )
        )
        for k, key in enumerate(("success", "reward")):
            x = np.array([eta for eta, _ in points])
            mean = np.array([v[key].mean() for _, v in points])
            cis = np.array([bootstrap_ci(v[key]) for _, v in points])
            axes[k].errorbar(
                x,
                mean,
                yerr=[mean - cis[:, 0], cis[:, 1] - mean],
                marker="o",
                capsize=3,
                label=mpl(f"cooperative-critic ({algorithm}{which})"),
            )
            for method, style in (("local", ":"), ("vf-chained", "--")):
                ref = [r for r in same if r.method == method and not r.given]
                if ref:
                    axes[k].axhline(
                        _per_seed(ref)[key].mean(),
                        linestyle=style,
                        color="gray",
                        label=mpl(f"{method} ({algorithm}{which})"),
                    )
    for ax, label in zip(axes, ("success rate %", "accumulated reward"), strict=True):
        ax.set_xlabel("eta (weight of the own critic)")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=6)
    fig.suptitle(mpl(f"{task}: cooperative-critic eta sensitivity"))
    fig.tight_layout()
    return lines + [""], _save(fig, path)


def _is_eta(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value)


def _binned(frame: pd.DataFrame, x: str, y: str, bins: int = 30) -> tuple[np.ndarray, np.ndarray]:
    if frame.empty:
        return np.array([]), np.array([])
    edges = np.linspace(frame[x].min(), frame[x].max() + 1, bins + 1)
    which = np.digitize(frame[x], edges) - 1
    means = frame.groupby(which)[y].mean()
    centres = (edges[:-1] + edges[1:]) / 2
    return centres[means.index], means.to_numpy()


def _training_figure(task: str, runs: list[Run], configs: list[str], path: Path) -> Path:
    """Figures 8-9: mean episode reward of each sub-behaviour over training steps."""
    cols = min(len(configs), 4)
    rows = -(-len(configs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False)
    for ax in axes.ravel()[len(configs) :]:
        ax.set_visible(False)
    for ax, config in zip(axes.ravel(), configs, strict=False):
        curves = pd.concat(
            [r.table("curves") for r in runs if r.configuration == config], ignore_index=True
        )
        for (stage, region), part in curves.groupby(["stage", "region"]):
            xs, ys = _binned(part, "step", "return")
            ax.plot(xs, ys, label=mpl(f"{region} (stage {stage})"))
        ax.set_title(mpl(config), fontsize=8)
        ax.set_xlabel("env steps", fontsize=7)
        ax.set_ylabel("episode reward", fontsize=7)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
        ax.tick_params(labelsize=6)
    fig.suptitle(mpl(f"{task}: training reward per sub-behaviour"), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _vf_figure(task: str, vf: pd.DataFrame, path: Path) -> Path:
    """Figure 10: value-function distance to single over training, 95% CI band."""
    groups = list(vf.groupby("configuration", sort=False))
    colours = plt.get_cmap("tab10" if len(groups) <= 10 else "tab20").colors  # one per line
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    for (config, part), colour in zip(groups, itertools.cycle(colours)):
        mean = part.groupby("step")[["mean", "low", "high"]].mean()
        ax.plot(mean.index, mean["mean"], label=mpl(config), color=colour)
        ax.fill_between(mean.index, mean["low"], mean["high"], alpha=0.25, color=colour)
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean abs(V - V_single)")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))  # off the curves
    ax.set_title(mpl(f"{task}: value-function distance to single"), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _success_figure(task: str, runs: list[Run], configs: list[str], path: Path) -> Path:
    """Success rate and success duration per configuration with 95% CIs across seeds."""
    # Horizontal bars, one row per configuration under its full name: readable at any count.
    fig, axes = plt.subplots(1, 2, figsize=(10, 1.0 + 0.38 * len(configs)), sharey=True)
    for k, (column, label) in enumerate(
        [("success", "success rate %"), ("length", "success duration")]
    ):
        means, errors = [], []
        for config in configs:
            per_seed = []
            for run in (r for r in runs if r.configuration == config):
                episodes = run.table("episodes")
                if column == "success":
                    per_seed.append(episodes["success"].mean() * 100)
                elif episodes["success"].any():
                    per_seed.append(episodes[episodes["success"]]["length"].mean())
            values = np.array(per_seed)
            lo, hi = bootstrap_ci(values) if values.size else (np.nan, np.nan)
            mean = values.mean() if values.size else np.nan
            means.append(mean)
            errors.append([mean - lo, hi - mean])
        axes[k].barh(range(len(configs)), means, xerr=np.array(errors).T, capsize=3)
        axes[k].set_yticks(range(len(configs)))
        axes[k].set_yticklabels([mpl(c) for c in configs], fontsize=7)
        axes[k].set_xlabel(label + " (95% CI across seeds)")
    axes[0].invert_yaxis()  # the table's order, top to bottom (the y axis is shared)
    fig.suptitle(mpl(f"{task}: success rate and success duration"), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


SCENE_SCRIPT = """
import sys, gymnasium as gym, matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import btbench.tasks
from btbench import registry
task = registry.task(sys.argv[1])
env = gym.make(task.env_id, render_mode="rgb_array", **task.env_kwargs)
env.reset(seed=0)
plt.imsave(sys.argv[2], env.render())
"""


def scene(task: str, path: Path) -> tuple[Path | None, str]:
    """Figure 6: a picture of the scene, where offscreen rendering works; else why not.

    Rendered in a child process: MuJoCo picks its GL backend at import, and a failed GL start
    must not take the report down. The child runs isolated (`python -I`: neither the working
    directory nor PYTHON* variables reach its imports) in an empty folder of its own; its
    picture is written to `path` (whose folder must exist) through `safe_write`."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with tempfile.TemporaryDirectory(prefix="btbench-scene-") as here:
        picture = Path(here) / "scene.png"
        try:
            result = subprocess.run(
                [sys.executable, "-I", "-c", SCENE_SCRIPT, task, str(picture)],
                cwd=here,
                capture_output=True,
                text=True,
                env=env,
                timeout=120,
            )
        except (OSError, subprocess.TimeoutExpired) as exc:
            return None, f"scene picture skipped: offscreen rendering failed ({exc})"
        if result.returncode != 0 or not picture.is_file():
            last = (result.stderr.strip().splitlines() or ["unknown error"])[-1]
            return None, f"scene picture skipped: offscreen rendering failed ({last[:160]})"
        safe_write.write_bytes(path, picture.read_bytes())
    return path, ""


def _save(fig: plt.Figure, path: Path) -> Path:
    return safe_write.save_figure(fig, path, dpi=140)
