"""`btbench paper`: the reproduction report as LaTeX, generated from stored results.

Every number in the .tex files is computed here from run folders (the tables of `btbench
report`, the same functions) or read from the task definitions (the paper's published rows);
none is typed into a template. The same inputs give byte-identical .tex files: references are
taken in name order, nothing carries a date or an absolute path, and every string from a
folder is escaped for LaTeX (`escape.latex`). Figures are PDFs drawn by the report's functions.

Layout written under OUT (default `paper/`):
    main.tex, references.bib       the report and the two papers it cites
    tables/*.tex                   booktabs tables, one float per file
    figures/*.pdf                  Figures 1-2 (grid rooms), 8-10, success, contrasts, eta
Files of an earlier generation in tables/ and figures/ that this one did not write are removed.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import pandas as pd

from btbench import contrasts, escape, plots, registry, report, report_env, report_input, safe_write
from btbench.errors import SpecError
from btbench.report_env import EnvResults, Estimate, TableRow

DEFAULT_REFERENCES = Path("results") / "reference"
FIGURE_WIDTH = r"width=\linewidth,height=0.42\textheight,keepaspectratio"
# The papers the report cites (references.bib). What we could read of CCP: its abstract and
# bibliographic record (results/calibration/ccp-papers.md); the seed paper is a manuscript.
BIBLIOGRAPHY = r"""@unpublished{kartasev,
  author = {Mart Karta{\v{s}}ev and Petter {\"O}gren},
  title  = {Improving the performance of Learned Controllers in Behavior Trees using Value
            Function Estimates at Switching Boundaries},
  note   = {Manuscript (IEEE journal format); the method reproduced here is its Sections IV-V}
}

@article{erskine2022developing,
  author  = {Jordan Erskine and Chris Lehnert},
  title   = {Developing Cooperative Policies for Multi-Stage Reinforcement Learning Tasks},
  journal = {IEEE Robotics and Automation Letters},
  year    = {2022},
  note    = {arXiv:2205.05230}
}
"""
# Where this reproduction departs from the paper, with the reason: (title, text, needs) where
# `needs` is the kind of task ("tabular", "learned" or "" for any) whose presence makes it apply.
DEVIATIONS = (
    (
        "Simulator and scene",
        "The paper trains in Unity ML-Agents; the push-box scene here is a MuJoCo scene built "
        "to the paper's description (Section V, Table I rewards), since the Unity scene is not "
        "published. Its geometry and dynamics are this suite's (tasks/pushbox), so absolute "
        "durations and rates are not the paper's.",
        "learned",
    ),
    (
        "Learner",
        "PPO and SAC are Stable-Baselines3's algorithms trained on batched environments (seed "
        "groups share one process), not ML-Agents' PPO; their settings are the suite's tiers, "
        "tuned on calibration seeds only.",
        "learned",
    ),
    (
        "Equal experience",
        "The suite's rule is that compared configurations train on the same total number of "
        "environment steps per seed (vf-chained's two stages share the budget the other "
        "methods spend in one); the paper does not say whether its configurations were "
        "matched. A contrast whose totals differ is flagged in its table.",
        "learned",
    ),
    (
        "Seeds and intervals",
        "The paper reports one training run per configuration. Here every configuration runs "
        "on several seeds; rates are means over seeds with bootstrap intervals across seeds, "
        "and differences between methods are paired by seed and by evaluation layout.",
        "learned",
    ),
    (
        "Decision rate",
        "Durations are converted to the paper's ML-Agents steps (the factor is in each "
        "table's note), since the scenes here decide at a lower rate.",
        "learned",
    ),
    (
        "Cooperative-critic's next critic",
        "Only the abstract of the CCP paper could be read, so how its next critic is defined "
        "where the next agent never acts is this suite's choice: the next region's value "
        "carried over the current region by Bellman backups (next_critic = extended), solved "
        "exactly on the grid rooms. References recorded before that choice ran the next "
        "region's own critic on its own replay.",
        "",
    ),
    (
        "Exact grid rooms",
        "The grid rooms are solved exactly (value iteration), not learned: they check Lemmas "
        "1-3 cell by cell, which the paper argues but does not compute.",
        "tabular",
    ),
)


@dataclass
class Reference:
    """One results folder of the paper: its runs, collected as `btbench report` reads them."""

    name: str  # shown and used in file names
    root: Path
    sweep: dict
    got: report_input.Collected
    table: pd.DataFrame
    manifests: list[dict] = field(default_factory=list)

    @property
    def title(self) -> str:
        suite, tier = self.sweep.get("suite"), self.sweep.get("tier")
        if suite and tier:
            return f"{self.name} (suite {suite}, tier {tier})"
        return self.name


@dataclass(frozen=True)
class Paper:
    main: Path
    tables: list[Path]
    figures: list[Path]


def default_roots(base: Path = DEFAULT_REFERENCES) -> list[Path]:
    """The committed references that hold finished run folders, in name order."""
    if not base.is_dir():
        raise SpecError(f"no RESULT_DIR given and {str(base)!r} is not a folder")
    roots = []
    for folder in sorted(p for p in base.iterdir() if p.is_dir()):
        got = report_input.collect([sweep_root(folder)], report.NEEDS)
        if got.rows:
            roots.append(folder)
    if not roots:
        raise SpecError(f"no RESULT_DIR given and no folder under {str(base)!r} holds runs")
    return roots


def sweep_root(folder: Path) -> Path:
    """The folder itself, or its `runs/` where a reference keeps its sweep there."""
    inner = folder / "runs"
    if not (folder / report_input.SWEEP).is_file() and (inner / report_input.SWEEP).is_file():
        return inner
    return folder


def write(roots: Iterable[Path] | None = None, out: Path = Path("paper")) -> Paper:
    """Generate the report under `out` from the finished runs under `roots` (default: every
    committed reference with run folders); `SpecError` if a root has nothing to report."""
    folders = [Path(r) for r in roots] if roots else default_roots()
    references = [_reference(folder) for folder in folders]
    names = [r.name for r in references]
    if len(set(names)) != len(names):
        raise SpecError(f"two RESULT_DIRs share a name ({', '.join(sorted(names))})")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        tables_dir = safe_write.real_dir(out / "tables")
        figures_dir = safe_write.real_dir(out / "figures")
    except OSError as exc:
        raise SpecError(f"--out {str(out)!r}: cannot write there ({exc.strerror})") from None
    written = Written(tables_dir, figures_dir)
    body: list[str] = []
    setup = written.table("setup", setup_table(references))
    with matplotlib.style.context("default"):
        for ref in references:
            body += _results_section(ref, written)
        body = _figures_1_2(references, written) + body
    main = safe_write.write_text(out / "main.tex", _main(references, setup, body, written))
    safe_write.write_text(out / "references.bib", BIBLIOGRAPHY)
    written.remove_stale()
    return Paper(main=main, tables=written.tables, figures=written.figures)


class Written:
    """The files of this generation, so that older ones can be removed."""

    def __init__(self, tables: Path, figures: Path) -> None:
        self.tables_dir, self.figures_dir = tables, figures
        self.tables: list[Path] = []
        self.figures: list[Path] = []
        self.contrasts: dict[str, list[contrasts.Row]] = {}  # reference name -> its contrasts

    def table(self, name: str, text: str) -> str:
        """Write tables/NAME.tex; the line that inputs it."""
        path = safe_write.write_text(self.tables_dir / f"{name}.tex", text)
        self.tables.append(path)
        return rf"\input{{tables/{name}}}"

    def figure(self, path: Path, caption: str, label: str) -> list[str]:
        """A drawn figures/*.pdf as a float."""
        self.figures.append(path)
        return [
            r"\begin{figure}[H]",
            r"\centering",
            rf"\includegraphics[{FIGURE_WIDTH}]{{figures/{path.stem}}}",
            rf"\caption{{{caption}}}",
            rf"\label{{fig:{label}}}",
            r"\end{figure}",
            "",
        ]

    def remove_stale(self) -> None:
        keep = set(self.tables) | set(self.figures)
        for folder, suffix in ((self.tables_dir, ".tex"), (self.figures_dir, ".pdf")):
            for path in folder.iterdir():
                if path.suffix == suffix and path.is_file() and path not in keep:
                    path.unlink()


def _reference(folder: Path) -> Reference:
    if not folder.exists():
        raise SpecError(f"result folder {str(folder)!r} does not exist")
    root = sweep_root(folder)
    got = report_input.collect([root], report.NEEDS)
    if not got.rows:
        raise SpecError(f"no finished runs under {str(folder)!r}")
    table = report.ordered(pd.DataFrame(got.rows), got.sweeps)
    manifests = [
        json.loads((Path(d) / "manifest.json").read_text()) for d in sorted(table["_run_dir"])
    ]
    name = file_name(folder.name if folder.name != "runs" else folder.parent.name)
    return Reference(name, root, got.sweeps[0] if got.sweeps else {}, got, table, manifests)


def file_name(text: str) -> str:
    """Letters, digits and hyphens: a name \\input and \\includegraphics read as it is."""
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-") or "x"


# Cells


def tex(text: object) -> str:
    """Text from a folder or a task definition, escaped; a minus before a digit typeset."""
    return re.sub(r"(?<![\w.])-(?=\d)", "$-$", escape.latex(text))


def _ci(value: Estimate | None, digits: int = 2) -> str:
    return tex(report_env.ci_text(value, digits))


def _pm(value: Estimate | None) -> str:
    return tex(report_env.pm_text(value))


def booktabs(
    columns: list[tuple[str, str]], rows: list[list[str]], caption: str, label: str, note: str = ""
) -> str:
    """A table float: (header, alignment) columns, rows of LaTeX cells (already escaped),
    scaled down to the text width where wider (\\fittable), with a note under it."""
    lines = [
        r"\begin{table}[H]",
        r"\centering",
        rf"\caption{{{caption}}}",
        rf"\label{{tab:{label}}}",
        r"\fittable{%",
        r"\begin{tabular}{" + "".join(a for _, a in columns) + "}",
        r"\toprule",
        " & ".join(h for h, _ in columns) + r" \\",
        r"\midrule",
    ]
    for row in rows:
        lines.append(r"\midrule" if row == ["midrule"] else " & ".join(row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}}"]
    if note:
        lines += [r"\par\smallskip", rf"{{\footnotesize {note}\par}}"]
    lines += [r"\end{table}", ""]
    return "\n".join(lines)


# Tables


def table2(results: EnvResults, caption: str, label: str) -> str:
    """Table II in booktabs: our rows, the paper's published row (italic) under its row."""
    columns = [
        ("configuration", "l"),
        (r"success \% [95\% CI]", "r"),
        (r"IQM success \%", "r"),
        ("accumulated reward", "r"),
        ("success duration", "r"),
        ("failure duration", "r"),
        (r"VF distance [95\% CI]", "r"),
    ]
    if results.exits:
        columns.append((r"better exit \% [95\% CI]", "r"))
    columns.append(("seeds", "r"))
    rows = []
    for row in results.rows:
        rows.append(_table2_cells(row, results.exits))
        if row.published:
            p = row.published
            cells = [r"\quad\textit{paper}", tex(p["success_rate"]), ""]
            cells += [tex(p[k]) for k in ("accumulated_reward", "success_duration")]
            cells += [tex(p["failure_duration"]), ""] + ([""] if results.exits else []) + [""]
            rows.append(cells)
    return booktabs(columns, rows, caption, label, tex(report_env.table2_note(results)))


def _table2_cells(row: TableRow, exits: bool) -> list[str]:
    cells = [
        tex(row.configuration),
        _ci(row.success),
        tex(f"{row.iqm_success:.2f}"),
        _pm(row.reward),
        _pm(row.success_duration),
        _pm(row.failure_duration),
        _ci(row.vf_distance, 3),
    ]
    if exits:
        cells.append(_ci(row.better_exit))
    return cells + [str(row.seeds)]


def contrast_table(found: list[contrasts.Row], caption: str, label: str) -> str:
    columns = [
        ("A", "l"),
        ("B", "l"),
        ("metric", "l"),
        ("A", "r"),
        ("B", "r"),
        (r"A $-$ B [95\% CI]", "r"),
        (r"P(A $>$ B)", "r"),
        ("$p$", "r"),
        ("verdict", "l"),
        ("pairs", "r"),
        ("env steps A / B", "l"),
    ]
    rows = []
    for row in found:
        c = row.contrast
        if row.budget_gap is None:
            budget = "n/a"
        else:
            budget = tex(f"{row.budget_gap * 100:.1f}% apart")
            if row.unequal:
                budget = rf"\textbf{{unequal: {budget}}}"
        if c is None:
            cells = ["n/a", "n/a", "n/a", "no common seed", "0"]
        else:
            cells = [
                tex(f"{c.difference:+.3g} [{c.low:+.3g}, {c.high:+.3g}]"),
                tex(f"{c.improvement:.2f}"),
                tex(f"{c.p:.3g}"),
                tex(c.verdict),
                tex(f"{c.pairs} {c.unit}"),
            ]
        rows.append(
            [tex(row.a), tex(row.b), tex(row.metric), tex(f"{row.mean_a:.3g}")]
            + [tex(f"{row.mean_b:.3g}")]
            + cells
            + [budget]
        )
    note = tex(report_env.contrast_note(any(r.unequal for r in found)).replace("**", ""))
    return booktabs(columns, rows, caption, label, note)


def eta_table(groups: list[report_env.EtaGroup], caption: str, label: str) -> str:
    columns = [
        ("algorithm", "l"),
        (r"$\eta$", "r"),
        (r"success \% [95\% CI]", "r"),
        (r"accumulated reward [95\% CI]", "r"),
        ("seeds", "r"),
    ]
    rows = []
    for group in groups:
        name = tex(group.algorithm.upper() + group.label)
        for eta, values in group.points:
            rows.append(
                [name, tex(f"{eta:g}"), _ci(report_env.ci(values["success"]))]
                + [_ci(report_env.ci(values["reward"])), str(len(values["success"]))]
            )
        for method, level in sorted(group.levels.items()):
            rows.append(
                [rf"\quad\textit{{{tex(method)}}}", "", tex(f"{level['success']:.2f}")]
                + [tex(f"{level['reward']:.2f}"), ""]
            )
    note = (
        "Cooperative-critic's actor maximises eta Q_own + (1 - eta) Q_next; eta = 1 is local. "
        "Means over seeds with bootstrap intervals across seeds; the italic rows are the mean "
        "of local and vf-chained of the same algorithm and tier."
    )
    return booktabs(columns, rows, caption, label, tex(note))


def exact_table(rows: pd.DataFrame, caption: str, label: str) -> str:
    """A grid-rooms task's exact metrics per configuration (values are seed-free)."""
    columns = [("configuration", "l")] + [(tex(h), "r") for _, h in report.TABULAR_COLUMNS]
    metric_columns = [c for c, _ in report.TABULAR_COLUMNS]
    per_config = rows.groupby("configuration", sort=False)[metric_columns].mean()
    cells = [
        [tex(config)] + [tex(report.fmt(float(v))) for v in values]
        for config, values in per_config.iterrows()
    ]
    note = (
        "Exact values (value iteration), the same for every seed. V* is the optimum of the "
        "whole task, V_config the value of the configuration's composed policy, V_pi its "
        "value under the task's reward: vf-chained reaches the optimum wherever the switching "
        "boundaries allow it (Lemmas 1-3), local does not."
    )
    return booktabs(columns, cells, caption, label, tex(note))


def setup_table(references: list[Reference]) -> str:
    columns = [
        ("reference", "l"),
        ("suite", "l"),
        ("tier", "l"),
        ("tasks", "r"),
        ("configurations", "r"),
        ("runs", "r"),
        ("seeds", "l"),
        ("env steps per seed", "l"),
        ("commits", "l"),
    ]
    rows = []
    for ref in references:
        table = ref.table
        steps = sorted({int(s) for s in table["steps"].dropna()}) if "steps" in table else []
        shown = f"{steps[0]:,}" + (f"-{steps[-1]:,}" if len(steps) > 1 else "") if steps else "n/a"
        shas = sorted({str(m.get("git_sha", ""))[:7] for m in ref.manifests} - {""})
        rows.append(
            [
                tex(ref.name),
                tex(ref.sweep.get("suite", "n/a")),
                tex(", ".join(sorted(set(table["tier"].astype(str))))),
                str(table["task"].nunique()),
                str(table["configuration"].nunique()),
                str(len(table)),
                tex(report_env.seed_list(sorted({int(s) for s in table["seed"]}))),
                tex(shown),
                tex(", ".join(shas) or "n/a"),
            ]
        )
    note = (
        "Every number of this report comes from these run folders (their manifests record "
        "the configuration, seed, versions, commit and timings); the commits are those of the "
        "code that ran them. Env steps per seed: each run's total (the range over its runs)."
    )
    return booktabs(
        columns, rows, "The stored results this report is generated from.", "setup", tex(note)
    )


# Sections


def _results_section(ref: Reference, written: Written) -> list[str]:
    lines = [rf"\subsection{{{tex(ref.title)}}}", ""]
    purpose = ref.sweep.get("purpose")
    if purpose:
        lines += [tex(purpose), ""]
    lines += _seed_warning(ref)
    for task, rows in ref.table.groupby("task", sort=True):
        task = str(task)
        stem = file_name(f"{ref.name}-{task}")
        lines += [rf"\subsubsection{{{tex(task)}}}", ""]
        if rows["_kind"].iloc[0] == "tabular":
            caption = f"Exact values on {tex(task)} ({tex(ref.title)})."
            lines += [written.table(f"{stem}-exact", exact_table(rows, caption, stem)), ""]
            continue
        lines += _env_task(ref, task, rows, stem, written)
    profile = _profile(ref, written)
    return lines + profile


def _seed_warning(ref: Reference) -> list[str]:
    calibration = set(report.calibration_seeds(ref.sweep)) if ref.sweep else set()
    shown = {int(s) for s in ref.table["seed"]}
    overlap = sorted(shown & calibration)
    if not overlap:
        return []
    return [
        rf"\textbf{{Not held out:}} seeds {tex(report_env.seed_list(overlap))} of this "
        "reference are calibration seeds of its suite (used while tuning the scene or the "
        "settings).",
        "",
    ]


def _env_task(
    ref: Reference, task: str, rows: pd.DataFrame, stem: str, written: Written
) -> list[str]:
    runs = report.env_runs(rows, ref.got)
    loaded = registry.task(task)
    named = [tuple(p) for p in ref.sweep.get("contrasts", [])]
    results = report_env.env_results(
        task,
        runs,
        loaded.probe_layouts,
        loaded.paper_table,
        rules=loaded.contrasts,
        named=named,
        step_scale=loaded.paper_steps_per_step,
    )
    where = f"{tex(task)}, {tex(ref.title)}"
    lines = [
        tex(loaded.description) + ".",
        "",
        written.table(f"{stem}-table2", table2(results, f"Table II on {where}.", f"{stem}-table2")),
        "",
    ]
    written.contrasts.setdefault(ref.name, []).extend(results.contrasts)
    if results.contrasts:
        caption = f"Contrasts on {where} (A $-$ B, paired by seed and evaluation layout)."
        lines += [
            written.table(
                f"{stem}-contrasts", contrast_table(results.contrasts, caption, f"{stem}-contrasts")
            ),
            "",
        ]
        lines += _verdicts(results.contrasts)
    if results.eta:
        caption = f"Cooperative-critic against $\\eta$ on {where}."
        lines += [written.table(f"{stem}-eta", eta_table(results.eta, caption, f"{stem}-eta")), ""]
    captions = {
        "training": f"Training reward per sub-behaviour on {where} (Figures 8-9 of the paper): "
        "a thin line per seed, the mean over seeds with its 95\\% band.",
        "success": f"Success rate and success duration on {where}: bars at the mean over seeds "
        "with 95\\% intervals, points the seeds.",
        "vf_distance": f"Value-function distance to single over training on {where} (Figure 10 "
        "of the paper).",
        "contrasts": f"The contrasts of {where} as a forest plot.",
        "eta": f"Cooperative-critic against $\\eta$ on {where}, local and vf-chained as lines.",
    }
    for path in report_env.draw(results, written.figures_dir, suffix=".pdf"):
        kind = path.stem.removeprefix(report_env.slug(task) + "_")
        renamed = path.with_name(f"{stem}-{file_name(kind)}.pdf")
        path.replace(renamed)
        lines += written.figure(renamed, captions[kind], renamed.stem)
    return lines


def _verdicts(found: list[contrasts.Row]) -> list[str]:
    """One sentence per success contrast: which is better, by how much, how sure."""
    items = []
    for row in found:
        c = row.contrast
        if c is None or row.metric != contrasts.METRICS[0][1]:
            continue
        verdict = c.verdict if c.verdict.startswith("no") else f"A is {c.verdict}"
        items.append(
            rf"\item {tex(row.a)} $-$ {tex(row.b)}: "
            + tex(f"{c.difference:+.3g} success points [{c.low:+.3g}, {c.high:+.3g}], ")
            + tex(f"p = {c.p:.3g} over {c.pairs} {c.unit}: {verdict}.")
        )
    if not items:
        return []
    return [r"\begin{itemize}", *items, r"\end{itemize}", ""]


def _profile(ref: Reference, written: Written) -> list[str]:
    learned = ref.table[ref.table["_kind"] == "learned"].dropna(subset=["success_rate"])
    if learned.empty:
        return []
    scores = {
        str(name): [g["success_rate"].to_numpy(dtype=float) for _, g in rows.groupby("task")]
        for name, rows in learned.groupby("configuration", sort=False)
    }
    path = written.figures_dir / f"{ref.name}-profiles.pdf"
    report_env.performance_profiles(scores, path)
    caption = (
        f"Performance profiles across the tasks of {tex(ref.title)}: the fraction of runs whose "
        "success rate exceeds tau, with a 95\\% stratified bootstrap band."
    )
    return written.figure(path, caption, f"{ref.name}-profiles")


def _figures_1_2(references: list[Reference], written: Written) -> list[str]:
    """Figures 1 and 2 of the paper from the first reference with the grid-room fig1 runs."""
    for ref in references:
        tabular = ref.table[ref.table["_kind"] == "tabular"].sort_values("seed")
        found: dict[tuple[str, str], pd.DataFrame] = {}
        for row in tabular.to_dict("records"):
            found.setdefault(
                (row["task"], row["configuration"]), ref.got.tables[row["_run_dir"]]["values"]
            )
        need = {
            (t, c)
            for t in ("gridrooms-fig1-a", "gridrooms-fig1-b")
            for c in ("local", "vf-chained")
        }
        if not need <= set(found):
            continue
        lines = [r"\subsection{Figures 1 and 2: the grid rooms}", ""]
        one = plots.figure1(
            found["gridrooms-fig1-a", "local"],
            found["gridrooms-fig1-b", "local"],
            written.figures_dir / "figure1.pdf",
        )
        lines += written.figure(
            one,
            f"Figure 1 of the paper, from {tex(ref.title)}: the map and the local sub-policies' "
            "exact value functions (Go to room 2 does not know which target is better).",
            "figure1",
        )
        two = plots.figure2(
            found["gridrooms-fig1-a", "vf-chained"],
            found["gridrooms-fig1-b", "vf-chained"],
            written.figures_dir / "figure2.pdf",
        )
        lines += written.figure(
            two,
            f"Figure 2 of the paper, from {tex(ref.title)}: Go to room 2 with the next "
            "controller's value at the switching boundary (vf-chained).",
            "figure2",
        )
        return lines
    return []


def _summary(references: list[Reference]) -> list[str]:
    """The abstract: what the stored results say, counted (no number typed here)."""
    learned = sum(int((r.table["_kind"] == "learned").sum()) for r in references)
    tabular = sum(int((r.table["_kind"] == "tabular").sum()) for r in references)
    return [
        r"\begin{abstract}",
        "This report is generated by \\texttt{btbench paper} from "
        + tex(f"{len(references)} stored result folders ({learned} learned runs, {tabular} exact ")
        + "grid-room runs). It reproduces the comparison of Kartašev and Ögren~\\cite{kartasev} "
        "between locally trained sub-policies, value-function chaining and a single policy, and "
        "adds the cooperative-critic method of Erskine and Lehnert~\\cite{erskine2022developing}. "
        "Each learned task has its Table II with intervals across seeds, the paired contrasts "
        "between methods with a verdict, and the training and value-function figures.",
        r"\end{abstract}",
        "",
    ]


def _limitations(references: list[Reference]) -> list[str]:
    items = []
    for ref in references:
        tiers = sorted(set(ref.table["tier"].astype(str)))
        seeds = ref.table.groupby(["task", "configuration"])["seed"].nunique()
        if "smoke" in tiers:
            items.append(
                rf"\item {tex(ref.name)} is a smoke tier: budgets that check that the pipeline "
                "runs end to end, not evidence about the methods."
            )
        few = int(seeds.min()) if len(seeds) else 0
        if ref.table["_kind"].eq("learned").any() and few < 10:
            items.append(
                rf"\item {tex(ref.name)} has as few as {few} seed{'s' if few != 1 else ''} per "
                "configuration: with 5 seeds or fewer a sign-flip test cannot reach p $<$ 0.05, "
                "and a bootstrap interval over so few seeds is close to their range."
            )
        if _seed_warning(ref):
            items.append(rf"\item {tex(ref.name)} shows calibration seeds (not held out).")
    items.append(
        r"\item Only results folders with their run folders can be reported; older references "
        "that kept their report alone are not part of this document."
    )
    return [r"\section{Limitations}", "", r"\begin{itemize}", *items, r"\end{itemize}", ""]


def _deviations(references: list[Reference], found: dict[str, list[contrasts.Row]]) -> list[str]:
    kinds = {str(k) for ref in references for k in ref.table["_kind"]}
    items = [
        rf"\item \textbf{{{tex(title)}.}} {tex(text)}"
        for title, text, needs in DEVIATIONS
        if not needs or needs in kinds
    ]
    unequal = {name: [r for r in rows if r.unequal] for name, rows in sorted(found.items())}
    broken = [
        f"{name}: {len({(r.a, r.b) for r in rows})} of {len({(r.a, r.b) for r in found[name]})} "
        f"contrasted pairs, up to {max(r.budget_gap for r in rows) * 100:.0f}% apart"
        for name, rows in unequal.items()
        if rows
    ]
    if broken:
        items.append(
            r"\item \textbf{Unequal experience in these references.} "
            + tex(
                "Contrasts on unequal totals (they also measure the extra experience): "
                + "; ".join(broken)
                + "."
            )
        )
    return [
        r"\section{Deviations from the paper}",
        "",
        r"\begin{itemize}",
        *items,
        r"\end{itemize}",
        "",
    ]


def _main(references: list[Reference], setup: str, body: list[str], written: Written) -> str:
    parts = [
        "% Generated by `btbench paper` from stored results: do not edit, regenerate.",
        r"\documentclass[10pt]{article}",
        r"\usepackage[margin=2.2cm]{geometry}",
        r"\usepackage[utf8]{inputenc}",
        r"\usepackage{amsmath}",
        r"\usepackage{booktabs}",
        r"\usepackage{float}",
        r"\usepackage{graphicx}",
        r"\usepackage[hidelinks]{hyperref}",
        r"\newcommand{\fittable}[1]{\resizebox{\ifdim\width>\linewidth\linewidth\else\width\fi}{!}{#1}}",
        r"\setcounter{topnumber}{4}",
        r"\setcounter{totalnumber}{6}",
        r"\renewcommand{\topfraction}{0.9}",
        r"\renewcommand{\textfraction}{0.05}",
        r"\renewcommand{\floatpagefraction}{0.8}",
        r"\sloppy",
        r"\title{Composing learned controllers in behavior trees: a btbench reproduction}",
        r"\author{Generated by btbench}",
        r"\date{}",
        r"\begin{document}",
        r"\maketitle",
        "",
        *_summary(references),
        r"\section{Set-up}",
        "",
        "Each result folder is a sweep of \\texttt{btbench run}: a suite's configurations "
        "(method, given controllers, parameters, algorithm) on its tasks, at one budget tier, "
        "over seeds. Rates and rewards are measured on evaluation episodes after training; the "
        "value-function distance is the mean absolute difference to the single policy's values "
        "over fixed probe states. Table~\\ref{tab:setup} lists the folders.",
        "",
        setup,
        "",
        *_deviations(references, written.contrasts),
        r"\section{Results}",
        "",
        *body,
        r"\clearpage",
        *_limitations(references),
        r"\bibliographystyle{plain}",
        r"\bibliography{references}",
        r"\end{document}",
        "",
    ]
    return "\n".join(parts)


@dataclass(frozen=True)
class Built:
    pdf: Path
    pages: int
    log: str  # pdflatex's log of the last pass


# What a clean build must not print (pdflatex's log of its last pass).
LOG_PROBLEMS = {
    "undefined reference": re.compile(r"LaTeX Warning: (Reference|Hyper reference) .* undefined"),
    "undefined citation": re.compile(r"LaTeX Warning: Citation .* undefined"),
    "overfull box": re.compile(r"Overfull \\[hv]box"),
    "missing file": re.compile(r"LaTeX Warning: File .* not found|! LaTeX Error: File"),
}


def build_pdf(main: Path, timeout: float = 300.0) -> Built:
    """Build main.pdf beside `main` with latexmk (pdflatex, bibtex); `SpecError` with the first
    error line if it fails or its log shows an undefined reference or citation, an overfull
    box or a missing file."""
    latexmk = shutil.which("latexmk")
    if latexmk is None:
        raise SpecError(
            "latexmk is not installed (Debian: apt-get install latexmk texlive-latex-recommended)"
        )
    main = Path(main)
    folder = main.parent
    command = [latexmk, "-pdf", "-interaction=nonstopmode", "-halt-on-error", main.name]
    try:
        done = subprocess.run(command, cwd=folder, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise SpecError(f"latexmk on {str(main)!r} ran past {timeout:.0f} s") from None
    log_path = main.with_suffix(".log")
    log = log_path.read_text(errors="replace") if log_path.is_file() else ""
    if done.returncode != 0:
        first = next((s for s in log.splitlines() if s.startswith("!")), done.stdout[-300:])
        raise SpecError(f"latexmk failed on {str(main)!r}: {first}")
    for problem, pattern in LOG_PROBLEMS.items():
        hit = pattern.search(log)
        if hit:
            raise SpecError(f"{str(main)!r} built with a problem ({problem}): {hit.group(0)}")
    pages = re.search(r"Output written on .*? \((\d+) pages?", log)
    return Built(main.with_suffix(".pdf"), int(pages.group(1)) if pages else 0, log)
