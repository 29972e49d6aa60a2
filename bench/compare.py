"""`btbench compare REFERENCE CANDIDATE`: did the candidate's results regress against the
reference's, configuration by configuration?

Runs are matched by their configuration's identity (the fingerprint without the seed: task,
method, parameters, given controllers, algorithm, tier and budget), never by name alone. Per
matched configuration and headline metric the verdict is one of regression, improvement, no
detectable change:
- learned tasks (success rate, accumulated reward, and the value-function distance to single
  where both sides have probes or their per-layout summary): Delta = candidate - reference over the
  seeds both ran, from a paired hierarchical bootstrap (seeds, then episodes within seeds;
  btbench.metrics), which carries the noise of the reference's seeds and episodes. A regression
  is Delta below -min_effect with one-sided confidence 1 - alpha (the (1 - alpha) quantile of the
  bootstrap Delta is below -min_effect); an improvement the mirror image; a change smaller
  than the metric's minimum effect is never a verdict, however many episodes show it;
- tabular tasks are exact: any metric or state value that moved by more than 1e-9 is a
  regression.
Each verdict says how many seeds and episodes it rests on. The exit status is 0 when nothing
regressed, 1 when something did, 2 on bad input (nothing comparable, different tiers).

Two pytest-benchmark JSON files (`--benchmark-json` of tests/benchmarks) compare as rates
relative to the raw baseline measured in the same run, since absolute times differ between
machines: in a benchmark's `extra_info` the rate whose name starts with "raw " is the baseline
(names ending in "%" are not rates); every other rate's ratio to it is compared, and a ratio
more than 10% worse than the reference's is a regression.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from btbench import registry, report_env, report_input
from btbench.errors import SpecError
from btbench.metrics import hierarchical_bootstrap
from btbench.report import NEEDS, TABULAR_COLUMNS, env_runs
from btbench.safe_write import write_text

EXACT = 1e-9  # a tabular change beyond this is a regression
# Learned headline metrics: column of the episodes table, and the default minimum effect.
LEARNED = {"success rate": ("success", 0.05), "accumulated reward": ("accumulated_reward", 0.1)}
VF = "VF distance to single"  # lower is better; minimum effect VF_EFFECT
VF_EFFECT = 0.05
REGRESSION, IMPROVEMENT, SAME = "regression", "improvement", "no detectable change"


@dataclass(frozen=True)
class Verdict:
    task: str
    configuration: str
    metric: str
    reference: float
    candidate: float
    verdict: str
    test: str  # what decided it, with what it rests on


# What compare reads of a run: a reference keeps its evaluation episodes, not its raw probes.
COMPARE_NEEDS: report_input.Needs = {
    "tabular": NEEDS["tabular"],
    "learned": {"metrics": {}, "episodes": NEEDS["learned"]["episodes"]},
}


def _groups(root: Path) -> tuple[dict[tuple[str, str], list[dict]], report_input.Collected]:
    got = report_input.collect([root], COMPARE_NEEDS)
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for row in got.rows:
        groups[row["task"], row["configuration_fingerprint"]].append(row)
    learned = pd.DataFrame([r for r in got.rows if r["_kind"] == "learned"])
    for task, rows in learned.groupby("task") if not learned.empty else ():
        _final_vf(str(task), rows.to_dict("records"), got)
    return groups, got


def _final_vf(task: str, rows: list[dict], got: report_input.Collected) -> None:
    """Each row's value-function distance to single per probe layout at its last checkpoint
    (`_vf`), from its probes or its stored `vf_distance`, where it has either."""
    for row in rows:
        tables = got.tables[row["_run_dir"]]
        for name in ("probes", "vf_distance"):
            found = report_input.read_optional(row["_run_dir"], name, report_env.TABLES[name])
            if found is not None:
                tables[name] = found
    runs = env_runs(pd.DataFrame(rows), got)
    by_dir = {row["_run_dir"]: row for row in got.rows}
    for i, table in report_env.layout_tables(runs, registry.task(task).probe_layouts).items():
        if not table.empty:
            last = table[table["step"] == table["step"].max()].sort_values("layout")
            by_dir[rows[i]["_run_dir"]]["_vf"] = last["distance"].to_numpy(float)


def compare(
    reference: Path,
    candidate: Path,
    alpha: float = 0.01,
    min_effect: dict[str, float] | None = None,
) -> list[Verdict]:
    """Every verdict, in a stable order; SpecError when nothing is comparable or the tiers
    differ."""
    if not 0.0 < alpha < 0.5:
        raise SpecError(f"--alpha must be in (0, 0.5), got {alpha}")
    effects = {name: effect for name, (_, effect) in LEARNED.items()} | {VF: VF_EFFECT}
    effects |= min_effect or {}
    ref, ref_got = _groups(reference)
    cand, cand_got = _groups(candidate)
    tiers = {r["tier"] for rows in ref.values() for r in rows}
    cand_tiers = {r["tier"] for rows in cand.values() for r in rows}
    if tiers and cand_tiers and tiers != cand_tiers:
        shown = f"reference {sorted(tiers)}, candidate {sorted(cand_tiers)}"
        raise SpecError(f"different tiers: {shown}")
    shared = sorted(set(ref) & set(cand))
    if not shared:
        raise SpecError(
            f"nothing comparable: no configuration of {str(candidate)!r} ran as in "
            f"{str(reference)!r} (same task, method, parameters, given, algorithm and tier)"
        )
    out = []
    for key in shared:
        a, b = _by_seed(ref[key]), _by_seed(cand[key])
        tables = ref_got.tables, cand_got.tables
        if a[0]["_kind"] == "tabular":
            out.extend(_exact(a, b, tables))
        else:
            out.extend(_learned(a, b, tables, alpha, effects))
    return out


def _by_seed(rows: list[dict]) -> list[dict]:
    return sorted(rows, key=lambda r: r["seed"])


def _label(rows: list[dict]) -> tuple[str, str]:
    return rows[0]["task"], rows[0]["_display"]


def _learned(ref, cand, tables, alpha, effects) -> list[Verdict]:
    seeds = sorted({r["seed"] for r in ref} & {r["seed"] for r in cand})
    if not seeds:
        return []
    ref = [r for r in ref if r["seed"] in seeds]
    cand = [r for r in cand if r["seed"] in seeds]
    out = []
    for metric, (column, _) in LEARNED.items():
        sides = [
            [tables[i][row["_run_dir"]]["episodes"][column].to_numpy(float) for row in rows]
            for i, rows in enumerate((ref, cand))
        ]
        episodes = [sum(len(v) for v in side) for side in sides]
        what = f"episodes {episodes[0]} vs {episodes[1]}"
        out.append(_verdict(ref, metric, sides, seeds, alpha, effects[metric], "episodes", what))
    if all("_vf" in row for row in ref + cand):
        sides = [[row["_vf"] for row in rows] for rows in (ref, cand)]
        what = f"{len(sides[0][0])} layouts (lower is better)"
        out.append(_verdict(ref, VF, sides, seeds, alpha, effects[VF], "probe layouts", what))
    return out


def _verdict(ref, metric, sides, seeds, alpha, threshold, inner: str, what: str) -> Verdict:
    """Regression / improvement / no change of one metric from the paired hierarchical
    bootstrap of `sides` (per-seed arrays of `inner` outcomes); for the VF distance lower is
    better, so a regression is a rise."""
    delta = hierarchical_bootstrap(*sides)
    low, high = np.quantile(delta, [alpha, 1.0 - alpha])
    rise, fall = low > threshold, high < -threshold
    worse, better = (rise, fall) if metric == VF else (fall, rise)
    verdict = REGRESSION if worse else IMPROVEMENT if better else SAME
    means = [float(np.mean([v.mean() for v in side])) for side in sides]
    test = (  # Delta as measured; the bootstrap gives its bounds (its draws centre near it)
        f"paired hierarchical bootstrap (seeds, then {inner}), Delta "
        f"{means[1] - means[0]:+.4g}, one-sided {1 - alpha:.0%} bounds [{low:+.4g}, "
        f"{high:+.4g}] against the minimum effect {threshold:g}; {len(seeds)} seeds "
        f"{seeds}, {what}"
    )
    return Verdict(*_label(ref), metric, means[0], means[1], verdict, test)


def _exact(ref, cand, tables) -> list[Verdict]:
    out = []
    seeds = sorted({r["seed"] for r in ref} & {r["seed"] for r in cand})
    pairs = [(a, b) for a in ref for b in cand if a["seed"] == b["seed"] and a["seed"] in seeds]
    for column, name in TABULAR_COLUMNS:
        worst = max(_change(a[column], b[column]) for a, b in pairs)
        verdict = REGRESSION if not worst <= EXACT else SAME
        test = f"exact: largest change {worst:.3g} over seeds {seeds} (allowed {EXACT:g})"
        values = [float(np.mean([p[i][column] for p in pairs])) for i in (0, 1)]
        out.append(Verdict(*_label(ref), name, *values, verdict, test))
    worst = 0.0
    for a, b in pairs:
        va = tables[0][a["_run_dir"]]["values"]["v_config"].to_numpy(float)
        vb = tables[1][b["_run_dir"]]["values"]["v_config"].to_numpy(float)
        if va.shape != vb.shape:
            worst = np.inf
            continue
        worst = max([worst, *(_change(x, y) for x, y in zip(va, vb, strict=True))])
    verdict = REGRESSION if not worst <= EXACT else SAME
    test = f"exact: largest change of a state's V_config {worst:.3g} (allowed {EXACT:g})"
    out.append(Verdict(*_label(ref), "state values", 0.0, worst, verdict, test))
    return out


RATE_TOLERANCE = 0.10  # a rate ratio this much worse than the reference's is a regression


def compare_benchmarks(reference: Path, candidate: Path) -> list[Verdict]:
    """Verdicts of the rates of two pytest-benchmark JSON files (module docstring)."""
    ref, cand = _rates(reference), _rates(candidate)
    out = []
    for name in sorted(set(ref) & set(cand)):
        for rate in sorted(set(ref[name]) & set(cand[name])):
            a, b = ref[name][rate], cand[name][rate]
            change = b / a - 1.0
            verdict = (
                REGRESSION
                if change < -RATE_TOLERANCE
                else IMPROVEMENT
                if change > RATE_TOLERANCE
                else SAME
            )
            test = f"ratio to the raw baseline of its own run, {change:+.1%} (allowed -10%)"
            out.append(Verdict("benchmarks", name, rate, a, b, verdict, test))
    if not out:
        raise SpecError(f"nothing comparable: no benchmark rate of {str(candidate)!r} is in both")
    return out


def _rates(path: Path) -> dict[str, dict[str, float]]:
    """Benchmark name -> rate name -> its ratio to the raw baseline of the same benchmark."""
    try:
        data = json.loads(Path(path).read_text())
        benchmarks = data["benchmarks"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SpecError(f"{str(path)!r} is not a pytest-benchmark JSON file ({exc})") from exc
    out = {}
    for bench in benchmarks:
        info = {
            k: float(v)
            for k, v in (bench.get("extra_info") or {}).items()
            if isinstance(v, int | float) and not k.endswith("%") and v > 0
        }
        raw = [k for k in info if k.startswith("raw ")]
        if len(raw) == 1:
            out[str(bench.get("name"))] = {
                f"{k} / {raw[0]}": v / info[raw[0]] for k, v in info.items() if k != raw[0]
            }
    return out


def _change(x: float, y: float) -> float:
    """|x - y|, 0 for equal infinities or two NaNs, inf when only one is NaN."""
    x, y = float(x), float(y)
    if x == y or (np.isnan(x) and np.isnan(y)):
        return 0.0
    return float(abs(x - y)) if not (np.isnan(x) or np.isnan(y)) else np.inf


def markdown(verdicts: list[Verdict]) -> str:
    lines = [
        "| task | configuration | metric | reference | candidate | verdict | test |",
        "|---|---|---|---|---|---|---|",
    ]
    for v in verdicts:
        cells = [v.task, v.configuration, v.metric, f"{v.reference:.4g}", f"{v.candidate:.4g}"]
        shown = f"**{v.verdict}**" if v.verdict == REGRESSION else v.verdict
        lines.append("| " + " | ".join([*cells, shown, v.test]) + " |")
    regressed = sum(v.verdict == REGRESSION for v in verdicts)
    lines += ["", f"{regressed} regression(s) in {len(verdicts)} verdicts."]
    return "\n".join(lines) + "\n"


def write(verdicts: list[Verdict], out: Path, meta: dict[str, Any]) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / "verdict.md", out / "verdict.json"
    head = f"# btbench compare\n\n{meta['reference']} -> {meta['candidate']}\n\n"
    write_text(md, head + markdown(verdicts))
    body = {**meta, "verdicts": [asdict(v) for v in verdicts]}
    write_text(js, json.dumps(body, indent=2, sort_keys=True, default=str) + "\n")
    return md, js


def regressions(verdicts: list[Verdict]) -> list[Verdict]:
    return [v for v in verdicts if v.verdict == REGRESSION]
