"""Contrasts of a committed reference whose run folders were not kept (issue 21).

The push-box references (pushbox-nightly, pushbox-paper, pushbox-paper-pi-e, pushbox-sac-nightly,
pushbox-gates-nightly, pushbox-gates-manual-nightly) were made on machines whose run folders
are gone; what remains of each run is its row in `report.csv` (per seed: success rate, mean
accumulated reward, total env steps, method, parameters, given, algorithm, tier). This script
applies the task's contrast rules (btbench.contrasts) to those rows, paired by seed only (the
per-episode tables, which would pair evaluation layouts too, are not there), and writes
`contrasts.md` beside the report (and as the last section of its `report.md`, marked as added
by this script): the rows' identities (labels carry their non-default
parameters) and the contrasts table with the same statistics as `btbench report`, with its
forest plot (`figures/TASK_contrasts_by_seed.png`). It also
rewrites the CSV's `folder` column, absolute paths of the machine that ran it, as the run
folder's path relative to its sweep folder (TASK/CONFIG/seed-N).

    python results/reference/csv_contrasts.py results/reference/pushbox-paper [more ...]
"""

import json
import sys
from pathlib import Path, PurePosixPath

import pandas as pd

from btbench import contrasts, registry
from btbench.report_env import _forest_figure, _seed_list, contrast_table
from btbench.report_input import _display_name
from btbench.suite import slug

CALIBRATION_SEEDS = {0, 1, 2}  # the built-in suites' (bench/suites/*.toml)


def _relative(folder: str) -> str:
    """.../SWEEP/TASK/CONFIG/seed-N -> TASK/CONFIG/seed-N."""
    parts = PurePosixPath(str(folder)).parts
    return str(PurePosixPath(*parts[-3:])) if len(parts) >= 3 else str(folder)


def _configs(rows: pd.DataFrame) -> list[contrasts.Config]:
    out = []
    for label, group in rows.groupby("label", sort=False):
        first = group.iloc[0]
        episodes = {
            int(r.seed): pd.DataFrame(
                {
                    "seed": [0],  # one pseudo-episode per seed: its means (pairs by seed only)
                    "success": [float(r.success_rate)],
                    "accumulated_reward": [float(r.accumulated_reward)],
                }
            )
            for r in group.itertuples()
        }
        given = tuple(g for g in str(first["given"]).split(",") if g and g != "nan")
        out.append(
            contrasts.Config(
                label=str(label),
                method=str(first["method"]),
                given=given,
                algorithm=str(first["algorithm"]),
                tier=str(first["tier"]),
                episodes=episodes,
                env_steps=float(group["steps"].mean()),
            )
        )
    return out


def _identities(rows: pd.DataFrame) -> list[str]:
    lines = [
        "| configuration | method | parameters | given | algorithm | tier | seeds | "
        "env steps per seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, group in rows.groupby("label", sort=False):
        first = group.iloc[0]
        params = json.loads(first["params"])
        shown = ", ".join(f"{k}={v}" for k, v in sorted(params.items())) or "defaults"
        given = str(first["given"]) if str(first["given"]) != "nan" else "none"
        steps = ", ".join(f"{s:,.0f}" for s in sorted(set(group["steps"])))
        seeds = _seed_list(sorted(int(s) for s in group["seed"]))
        lines.append(
            f"| {label} | {first['method']} | {shown} | {given or 'none'} | "
            f"{first['algorithm']} | {first['tier']} | {seeds} | {steps} |"
        )
    return lines


def contrasts_md(reference: Path) -> str:
    rows = pd.read_csv(reference / "report.csv")
    rows["label"] = [
        _display_name(
            {"configuration": r.configuration, "method": r.method, "params": json.loads(r.params)}
        )
        for r in rows.itertuples()
    ]
    parts = [
        f"# Contrasts of `{reference.name}` (from its report.csv)",
        "",
        "Made by `python results/reference/csv_contrasts.py` from the per-run rows of "
        "`report.csv`: this reference's run folders were not kept, so the contrasts pair runs "
        "by seed only (not by evaluation layout), with the statistics of `btbench report` "
        "(BCa bootstrap over seeds, sign-flip p-value, P(A > B) over seeds).",
        "",
    ]
    for task, group in rows.groupby("task", sort=True):
        rules = registry.task(str(task)).contrasts
        found = contrasts.rows(_configs(group), rules)
        parts += [f"## {task}", "", *_identities(group), ""]
        shown = sorted({int(s) for s in group["seed"]} & CALIBRATION_SEEDS)
        if shown:
            parts += [
                f"Warning: seeds {', '.join(map(str, shown))} are calibration seeds of the "
                "built-in suites (used while tuning the scene or the settings): these results "
                "are not held out; with 3 seeds a 95% interval over seeds is their range.",
                "",
            ]
        if found:
            parts += ["Contrasts (A - B, paired by seed):", "", *contrast_table(found), ""]
            figure = reference / "figures" / f"{slug(str(task))}_contrasts_by_seed.png"
            if _forest_figure(str(task), found, figure) is not None:
                parts += [f"![{figure.stem}](figures/{figure.name})", ""]
        else:
            parts += ["No contrast of the task's rules has both sides here.", ""]
    return "\n".join(parts)


BEGIN, END = "<!-- contrasts from report.csv: begin -->", "<!-- contrasts from report.csv: end -->"


def _into_report(reference: Path, text: str) -> None:
    """The contrasts as the report's last section (replacing an earlier one), marked as
    added by this script, not by `btbench report`."""
    report = (reference / "report.md").read_text()
    if BEGIN in report:
        report = report[: report.index(BEGIN)].rstrip("\n") + report[report.index(END) + len(END) :]
    body = text.split("\n", 1)[1].replace("\n## ", "\n### ")
    block = f"{BEGIN}\n## Contrasts (added by results/reference/csv_contrasts.py)\n{body}\n{END}\n"
    (reference / "report.md").write_text(report.rstrip("\n") + "\n\n" + block)


def main() -> None:
    for name in sys.argv[1:]:
        reference = Path(name)
        text = contrasts_md(reference)
        (reference / "contrasts.md").write_text(text)
        _into_report(reference, text)
        table = pd.read_csv(reference / "report.csv")
        if "folder" in table.columns:
            table["folder"] = [_relative(f) for f in table["folder"]]
            table.to_csv(reference / "report.csv", index=False)
        print(f"wrote {reference / 'contrasts.md'}")


if __name__ == "__main__":
    main()
