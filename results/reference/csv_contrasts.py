"""Contrasts of a committed reference whose run folders were not kept (issue 21).

The push-box references (pushbox-nightly, pushbox-paper, pushbox-paper-pi-e,
pushbox-gates-manual-nightly; pushbox-sac-nightly and pushbox-gates-nightly until their 10-seed
reruns) were made on machines whose run folders are gone; what remains of each run is its row in
`report.csv` (per seed: success rate, mean accumulated reward, total env steps, method,
parameters, given, algorithm, tier). This script applies the task's contrast rules
(btbench.contrasts) to those rows, paired by seed only (the per-episode tables, which would pair
evaluation layouts too, are not there), and writes `contrasts.md` beside the report (and as the
last section of its `report.md`, marked as added by this script): the rows' identities (labels
carry their non-default parameters) and the contrasts table with the same statistics as
`btbench report`, with its forest plot (`figures/TASK_contrasts_by_seed.png`). It also rewrites
the CSV's `folder` column, absolute paths of the machine that ran it, as the run folder's path
relative to its sweep folder (TASK/CONFIG/seed-N).

    python results/reference/csv_contrasts.py results/reference/pushbox-paper [more ...]
"""

import json
import sys
from pathlib import Path, PurePosixPath

import pandas as pd

from btbench import contrasts, registry, report_env
from btbench.report_input import _display_name
from btbench.suite import slug

CALIBRATION_SEEDS = {0, 1, 2}  # the built-in suites' (bench/suites/*.toml)


def _relative(folder: str) -> str:
    """.../SWEEP/TASK/CONFIG/seed-N -> TASK/CONFIG/seed-N."""
    parts = PurePosixPath(str(folder)).parts
    return str(PurePosixPath(*parts[-3:])) if len(parts) >= 3 else str(folder)


def _runs(rows: pd.DataFrame) -> list[report_env.Run]:
    """The CSV's rows as the report's runs: one pseudo-episode per run holding its means (so
    a contrast pairs them by seed only) and its total env steps."""
    runs = []
    for r in rows.itertuples():
        episodes = pd.DataFrame(
            {
                "seed": [0],
                "success": [float(r.success_rate)],
                "accumulated_reward": [float(r.accumulated_reward)],
            }
        )
        tables = {"episodes": episodes, "metrics": pd.DataFrame([{"env_steps": float(r.steps)}])}
        given = tuple(g for g in str(r.given).split(",") if g and g != "nan")
        params = json.loads(r.params)
        runs.append(
            report_env.Run(
                r.label, r.method, given, int(r.seed), tables, r.algorithm, params, r.tier
            )
        )
    return runs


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
        runs = _runs(group)
        found = contrasts.rows(
            report_env._contrast_configs(runs), registry.task(str(task)).contrasts
        )
        parts += [f"## {task}", "", *report_env.identities(runs, CALIBRATION_SEEDS)]
        if found:
            parts += [
                "Contrasts (A - B, paired by seed):",
                "",
                *report_env.contrast_table(found),
                "",
            ]
            figure = reference / "figures" / f"{slug(str(task))}_contrasts_by_seed.png"
            if report_env._forest_figure(str(task), found, figure) is not None:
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
