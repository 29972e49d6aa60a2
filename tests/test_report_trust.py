"""`btbench report` on results folders from other people: nothing from a folder or the working
directory is executed, nothing is written outside the output folder or through a link, every
string is escaped for its format, damaged runs are listed instead of raised, and no run is
counted twice or pooled with a run of another identity."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from btbench import escape, registry, report  # noqa: E402
from btbench.cli import main  # noqa: E402
from btbench.errors import SpecError  # noqa: E402
from btbench.storage import manifest_fingerprint  # noqa: E402

TASK = "gridrooms-fig1-a"
SUITE = f"""
name = "one"
tasks = ["{TASK}"]
seeds = [0, 1]
[[configuration]]
method = "local"
[[configuration]]
method = "vf-chained"
"""
REFERENCE = Path(__file__).parents[1] / "results/reference/metaworld-nightly/runs"
MARKER_MODULE = 'open({marker!r}, "w").write("imported")\n'


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """Four finished exact runs (local and vf-chained, seeds 0 and 1), made once: in `grid/`
    as they are, in `plain/` with values tables that are not grids (the report then draws no
    heatmaps: faster, for the tests that do not look at figures)."""
    base = tmp_path_factory.mktemp("built")
    (base / "one.toml").write_text(SUITE)
    assert main(["run", str(base / "one.toml"), "--out", str(base / "grid"), "--workers", "1"]) == 0
    shutil.copytree(base / "grid", base / "plain")
    for values in (base / "plain").glob("*/*/seed-*/values.parquet"):
        pd.read_parquet(values).drop(columns="layer").to_parquet(values)
    return base


@pytest.fixture
def sweep(built, tmp_path) -> Path:
    """A fresh copy of the four runs (no heatmaps drawn), free to damage."""
    return Path(shutil.copytree(built / "plain", tmp_path / "sweep", symlinks=True))


@pytest.fixture
def grid_sweep(built, tmp_path) -> Path:
    """A fresh copy of the four runs as they are (their report draws the heatmap)."""
    return Path(shutil.copytree(built / "grid", tmp_path / "sweep", symlinks=True))


def _manifest(run: Path) -> dict:
    return json.loads((run / "manifest.json").read_text())


def _edit(run: Path, config: dict | None = None, **fields) -> None:
    """Change a run's manifest; its fingerprint is then recomputed (as for older manifests)."""
    manifest = _manifest(run)
    manifest.pop("fingerprint", None)
    manifest["config"].update(config or {})
    manifest.update(fields)
    (run / "manifest.json").write_text(json.dumps(manifest))


def _copy(sweep: Path, to: str, source: str = "local/seed-0", seed: int | None = None) -> Path:
    """A copy of one run under `TASK/to`, made a run of its own with `seed`."""
    run = Path(shutil.copytree(sweep / TASK / source, sweep / TASK / to))
    if seed is not None:
        _edit(run, {"seed": seed})
    return run


def _listed(markdown: str, path: str, reason: str) -> bool:
    """Whether the "Not reported" section lists `path` with a reason starting with `reason`."""
    section = markdown.split("## Not reported", 1)[1].split("\n## ", 1)[0]
    item = f"- {escape.markdown(path)}: {escape.markdown(reason)}"
    return any(line.startswith(item) for line in section.splitlines())


def _cells(line: str) -> list[str]:
    """A Markdown table row split at its unescaped pipes."""
    return re.split(r"(?<!\\)\|", line)


# Escaping: pure functions.


def test_markdown_escape_keeps_text_literal_and_on_one_line():
    assert escape.markdown("a|b") == r"a\|b"
    assert escape.markdown("x\ny\r\nz\u2028w") == "x y  z w"
    assert escape.markdown("\\`*_[]<>#") == r"\\\`\*\_\[\]\<\>\#"
    assert escape.markdown("\x1b[31mred\u202e") == r" \[31mred"  # no terminal or bidi codes
    assert escape.markdown("_x_ *y* a__b") == r"\_x\_ \*y\* a\_\_b"
    # Inside a word `_` cannot open emphasis (CommonMark): names stay readable.
    assert escape.markdown("pi_D Move To (VF) + Push") == "pi_D Move To (VF) + Push"


def test_latex_escape_prints_every_special_character_as_itself():
    assert escape.latex("pi_A & 50%") == r"pi\_A \& 50\%"
    assert escape.latex(r"\end{document}") == r"\textbackslash{}end\{document\}"
    assert escape.latex("$x^2$ ~ #1") == r"\$x\textasciicircum{}2\$ \textasciitilde{} \#1"
    assert escape.latex("a<b>c|d") == r"a\textless{}b\textgreater{}c\textbar{}d"
    assert escape.latex("two\nlines") == "two lines"


@pytest.mark.parametrize(
    ("cell", "safe"),
    [
        ("=HYPERLINK(1)", "'=HYPERLINK(1)"),
        ("+1", "'+1"),
        ("-1+2", "'-1+2"),
        ("@SUM(A1)", "'@SUM(A1)"),
        ("\tx", "'\tx"),
        ("\rx", "'\rx"),
        ("local", "local"),
        ("a=b", "a=b"),
        (-11.5, -11.5),
        (3, 3),
        (None, None),
    ],
)
def test_csv_cell_neutralises_formulas_only_in_strings(cell, safe):
    assert escape.csv_cell(cell) == safe


def test_mpl_escape_draws_dollars_as_text():
    name = r"eta $\frac{1}{$ cost"  # an even number of `$`: mathtext, and invalid
    assert escape.mpl(name) == r"eta \$\frac{1}{\$ cost"
    assert escape.mpl("a\nb") == "a b"
    fig = plt.figure()
    try:
        fig.text(0, 0, escape.mpl(name))
        fig.canvas.draw()  # unescaped, the same name raises a mathtext ParseFatalException
        assert fig.texts[0].get_window_extent().width > 0
        fig.texts[0].set_text(name)
        with pytest.raises(ValueError):
            fig.canvas.draw()
    finally:
        plt.close(fig)


# Escaping in the report.


def test_names_from_manifests_cannot_inject_markdown_lines_columns_or_csv_formulas(sweep, tmp_path):
    evil = "local | 0 | 0\n## injected heading\n| x | y |"
    formula = '=HYPERLINK("http://example.com","x")'
    for seed in (0, 1):
        _edit(sweep / TASK / "local" / f"seed-{seed}", {"configuration": evil})
        _edit(sweep / TASK / "vf-chained" / f"seed-{seed}", {"configuration": formula})
    out = tmp_path / "elsewhere" / "report"
    made = report.write(sweep, out)
    markdown = made.markdown.read_text()
    assert "\n## injected" not in markdown and "\n| x |" not in markdown
    table = [line for line in markdown.splitlines() if line.startswith("|")]
    assert len(table) == 4  # header, rule, two configurations
    assert {len(_cells(line)) for line in table} == {len(_cells(table[0]))}
    assert f"| {escape.markdown(evil)} |" in markdown
    csv = pd.read_csv(made.csv, keep_default_na=False)
    assert set(csv["configuration"]) == {evil, "'" + formula}
    assert csv["expected_return"].dtype == float and (csv["expected_return"] < 0).all()
    first = csv[(csv["method"] == "local") & (csv["seed"] == 0)]["folder"].item()
    assert first == os.path.relpath(sweep / TASK / "local" / "seed-0", out)  # relative to --out
    assert all((out / folder / "manifest.json").is_file() for folder in csv["folder"])


# Damaged input.


def _write_bad_parquet(run: Path, name: str, how: str) -> None:
    path = run / f"{name}.parquet"
    if how == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    elif how == "garbage":
        path.write_bytes(b"PAR1 this is not parquet PAR1")
    elif how == "missing":
        path.unlink()


def test_damaged_runs_are_listed_with_the_reason_and_the_rest_reported(sweep):
    def manifest(name: str, text: str) -> None:
        (_copy(sweep, f"{name}/seed-0") / "manifest.json").write_text(text)

    manifest("empty-manifest", "")
    manifest("list-manifest", "[1, 2]")
    manifest("no-config", '{"status": "complete"}')
    for i, key in enumerate(("tier", "task", "configuration", "seed")):
        run = _copy(sweep, f"no-{key}/seed-0", seed=10 + i)
        m = _manifest(run)
        del m["config"][key]
        (run / "manifest.json").write_text(json.dumps(m))
    _edit(_copy(sweep, "seed-text/seed-0"), {"seed": "0"})
    _edit(_copy(sweep, "unknown-task/seed-0", seed=20), {"task": "no-such-task"})
    _edit(_copy(sweep, "failed/seed-0", seed=21), status="failed", error="TrainingDiverged: nan")
    _edit(_copy(sweep, "running/seed-0", seed=22), status="running")
    _copy(sweep, "local/seed-5.partial", seed=23)
    for i, (name, how) in enumerate(
        [("metrics", "truncated"), ("values", "garbage"), ("values", "missing")]
    ):
        _write_bad_parquet(_copy(sweep, f"{name}-{how}/seed-0", seed=30 + i), name, how)
    lacking = _copy(sweep, "metrics-lacking/seed-0", seed=40)
    pd.read_parquet(lacking / "metrics.parquet").drop(columns="expected_return").to_parquet(
        lacking / "metrics.parquet"
    )
    linked = _copy(sweep, "metrics-link/seed-0", seed=41)
    (linked / "metrics.parquet").unlink()
    (linked / "metrics.parquet").symlink_to(sweep / TASK / "local/seed-0/metrics.parquet")
    # The cells the sweep expects: three of the runs, one whose folder holds another run
    # (another fingerprint), one absent, and two listed already (failed, unfinished) that must
    # not be listed twice.
    expected_cells = {
        "local/seed-0": _fingerprint(sweep, "local", 0),
        "vf-chained/seed-0": _fingerprint(sweep, "vf-chained", 0),
        "vf-chained/seed-1": _fingerprint(sweep, "vf-chained", 1),
        "local/seed-1": "f" * 16,
        "local/seed-7": "0" * 16,
        "failed/seed-0": "1" * 16,
        "local/seed-5": "2" * 16,
    }
    info = json.loads((sweep / "sweep.json").read_text())
    info["cells"] = [{"path": f"{TASK}/{k}", "fingerprint": v} for k, v in expected_cells.items()]
    (sweep / "sweep.json").write_text(json.dumps(info))
    made = report.write(sweep)
    markdown = made.markdown.read_text()
    expected = {
        "empty-manifest": "corrupt manifest.json: Expecting value: line 1 column 1",
        "list-manifest": "manifest.json is not a JSON object",
        "no-config": "manifest.json lacks config",
        "no-tier": "manifest.json lacks config.tier",
        "no-task": "manifest.json lacks config.task",
        "no-configuration": "manifest.json lacks config.configuration",
        "no-seed": "manifest.json lacks config.seed",
        "seed-text": "manifest.json: config.seed is not an integer",
        "unknown-task": "task 'no-such-task' not available: unknown task 'no-such-task'",
        "failed": "failed: TrainingDiverged: nan",
        "running": "unfinished (status 'running')",
        "metrics-truncated": "corrupt metrics.parquet:",
        "values-garbage": "corrupt values.parquet:",
        "values-missing": "missing values.parquet",
        "metrics-lacking": "metrics.parquet lacks column 'expected_return'",
        "metrics-link": "corrupt metrics.parquet: a symbolic link (not followed)",
    }
    for name, reason in expected.items():
        assert _listed(markdown, f"{TASK}/{name}/seed-0", reason), name
    assert _listed(markdown, f"{TASK}/local/seed-5.partial", "unfinished (.partial)")
    assert _listed(markdown, f"{TASK}/local/seed-7", "missing: expected by sweep.json")
    stale = _fingerprint(sweep, "local", 1)
    assert _listed(
        markdown,
        f"{TASK}/local/seed-1",
        f"missing: expected by sweep.json (the folder holds run {stale}, not {'f' * 16})",
    )
    assert markdown.count(escape.markdown(f"{TASK}/failed/seed-0")) == 1
    assert markdown.count(escape.markdown(f"{TASK}/local/seed-5")) == 1  # as .partial only
    assert "4 runs reported, 19 not" in markdown
    assert len(made.table) == 4 and set(made.table["configuration"]) == {"local", "vf-chained"}
    assert len(pd.read_csv(made.csv)) == 4


def test_a_learned_run_with_a_damaged_table_is_listed_and_the_rest_reported(tmp_path, monkeypatch):
    source = REFERENCE / "metaworld-pick-place"
    if not source.exists():
        pytest.skip("the metaworld reference runs are not in this checkout")
    root = tmp_path / "learned"
    for folder in ("VF_SAC/seed-0", "Single_SAC/seed-0", "VF_SAC/seed-1", "VF_SAC/seed-2"):
        shutil.copytree(source / folder, root / "metaworld-pick-place" / folder)
    shutil.copytree(source / "CCP_SAC/seed-0", root / "metaworld-pick-place/CCP_SAC/seed-0")
    damaged = root / "metaworld-pick-place" / "VF_SAC"
    _write_bad_parquet(damaged / "seed-1", "probes", "truncated")
    episodes = pd.read_parquet(damaged / "seed-2" / "episodes.parquet")
    episodes.drop(columns="success").to_parquet(damaged / "seed-2" / "episodes.parquet")
    ragged = root / "metaworld-pick-place/CCP_SAC/seed-0/probes.parquet"
    probes = pd.read_parquet(ragged)
    probes["values"] = [values[: 10 + i] for i, values in enumerate(probes["values"])]
    probes.to_parquet(ragged)
    # The scene child neither imports from the working directory nor from PYTHONPATH.
    evil = tmp_path / "evil"
    evil.mkdir()
    (evil / "gymnasium.py").write_text(MARKER_MODULE.format(marker=str(evil / "MARKER")))
    monkeypatch.chdir(evil)
    monkeypatch.setenv("PYTHONPATH", str(evil))
    registry.task("metaworld-pick-place")  # loaded here with the real GL backend, so that
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")  # the scene child fails fast
    markdown = report.write(root, tmp_path / "out").markdown.read_text()
    assert not (evil / "MARKER").exists()
    assert "scene picture skipped" in markdown and "No module named" not in markdown
    assert _listed(markdown, "metaworld-pick-place/VF_SAC/seed-1", "corrupt probes.parquet:")
    assert _listed(
        markdown, "metaworld-pick-place/VF_SAC/seed-2", "episodes.parquet lacks column 'success'"
    )
    assert _listed(
        markdown,
        "metaworld-pick-place/CCP_SAC/seed-0",
        "probes.parquet: column 'values' does not hold numeric arrays of one length",
    )
    assert "| VF (SAC) |" in markdown and "| Single (SAC) |" in markdown
    assert "| CCP (SAC) |" not in markdown
    assert re.search(r"\| VF \(SAC\) \|.*\| 1 \|$", markdown, re.MULTILINE)  # one seed left


def _fingerprint(sweep: Path, configuration: str, seed: int) -> str:
    return manifest_fingerprint(_manifest(sweep / TASK / configuration / f"seed-{seed}"))


UNREADABLE_SWEEPS = {
    '["local", "vf-chained"]': "not a JSON object",
    "{garbage": "Expecting property name",
    '{"suite": "one", "tier": "smoke", "cells": "all"}': "cells is not a list",
    '{"suite": "one", "tier": 3}': "tier is not a string",
    '{"cells": [{"path": "../../etc", "fingerprint": "x"}]}': "cells is not a list",
}


def test_an_unreadable_sweep_json_is_noted_and_ignored(sweep, tmp_path):
    roots = []
    for i, text in enumerate(UNREADABLE_SWEEPS):
        roots.append(Path(shutil.copytree(sweep, tmp_path / f"root{i}")))
        (roots[-1] / "sweep.json").write_text(text)
    made = report.write(roots, tmp_path / "out")
    markdown = made.markdown.read_text()
    for root, why in zip(roots, UNREADABLE_SWEEPS.values(), strict=True):
        assert (
            f"- {escape.markdown(root)}/sweep.json unreadable: {escape.markdown(why)}" in markdown
        )
    assert len(made.table) == 4  # the copies in the other roots are duplicates


def test_nothing_reportable_is_a_one_line_error(sweep, capsys):
    for run in sorted(sweep.glob(f"{TASK}/*/seed-*")):
        _edit(run, status="failed", error="Boom: no")
    with pytest.raises(SpecError, match=r"no finished runs under .*4 not reported, e\.g\."):
        report.write(sweep)
    capsys.readouterr()
    assert main(["report", str(sweep)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "failed: Boom: no" in error[0]


# Counting and identity.


def test_each_run_counts_once_whatever_the_roots_and_a_copy_is_a_duplicate(sweep):
    _copy(sweep, "local-copy/seed-0")
    made = report.write([sweep, sweep, sweep / TASK, sweep / TASK / "local"])
    assert len(made.table) == 4
    markdown = made.markdown.read_text()
    section = markdown.split("## Not reported", 1)[1].split("\n## ", 1)[0]
    assert section.count("\n- ") == 1  # only the copy: nested roots are no duplicates
    copy, first = sweep / TASK / "local-copy/seed-0", sweep / TASK / "local/seed-0"  # roots: 4
    assert f"- {escape.markdown(copy)}: duplicate of {escape.markdown(first)}" in section


def test_one_name_for_two_identities_gives_two_rows_not_one(sweep, tmp_path):
    # local again at another tier; vf-chained again at the same tier with another budget.
    nightly, other = tmp_path / "nightly", tmp_path / "other"
    shutil.copytree(sweep / TASK / "local", nightly / TASK / "local")
    shutil.copytree(sweep / TASK / "vf-chained", other / TASK / "vf-chained")
    for run in nightly.glob(f"{TASK}/local/seed-*"):
        _edit(run, {"tier": "nightly"})
    for run in other.glob(f"{TASK}/vf-chained/seed-*"):
        _edit(run, {"budget": {"steps": 5}})
    made = report.write([sweep, nightly, other], tmp_path / "out")
    groups = [
        manifest_fingerprint(_manifest(root / TASK / "vf-chained" / "seed-0"), seed=False)
        for root in (sweep, other)
    ]
    assert set(made.table["configuration"]) == {
        "local [tier smoke]",
        "local [tier nightly]",
        *(f"vf-chained [#{group[:6]}]" for group in groups),
    }
    assert (made.table.groupby("configuration")["seed"].count() == 2).all()
    markdown = made.markdown.read_text()
    assert "Not pooled: the name local stands for 2 configurations" in markdown
    assert "Not pooled: the name vf-chained stands for 2 configurations" in markdown
    assert "Not reported" not in markdown


# Writing.


def test_links_in_the_output_folder_are_replaced_never_followed(grid_sweep, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.txt").write_text("keep me")
    (outside / "figures").mkdir()
    (grid_sweep / "report.md").symlink_to(outside / "precious.txt")
    (grid_sweep / "report.csv").symlink_to(outside / "precious.csv")  # dangling: must stay absent
    (grid_sweep / "figures").symlink_to(outside / "figures", target_is_directory=True)
    made = report.write(grid_sweep)
    assert (outside / "precious.txt").read_text() == "keep me"
    assert sorted(p.name for p in outside.rglob("*")) == ["figures", "precious.txt"]
    for path in (made.markdown, made.csv, grid_sweep / "figures", *made.figures):
        assert not path.is_symlink()
    assert made.figures and all(p.parent == grid_sweep / "figures" for p in made.figures)
    assert not list(grid_sweep.rglob(".*.tmp"))


def test_report_cli_executes_nothing_from_the_working_directory(grid_sweep, tmp_path):
    """The acceptance test: modules in the working directory that would write a marker if
    imported, and links in the results folder (report.md, a figure) to a file outside."""
    btbench = Path(sys.executable).with_name("btbench")
    if not btbench.exists():
        pytest.skip("the btbench console script is not installed next to this python")
    evil = tmp_path / "evil"
    evil.mkdir()
    for module in ("gymnasium", "numpy", "pandas", "matplotlib"):
        (evil / f"{module}.py").write_text(MARKER_MODULE.format(marker=str(evil / "MARKER")))
    target = tmp_path / "target.md"
    target.write_text("not yours")
    (grid_sweep / "report.md").symlink_to(target)
    (grid_sweep / "figures").mkdir()
    figure = grid_sweep / "figures" / f"{TASK}.png"
    figure.symlink_to(target)
    env = {**os.environ, "PYTHONPATH": ""}
    result = subprocess.run(
        [str(btbench), "report", str(grid_sweep)], cwd=evil, capture_output=True, text=True, env=env
    )
    assert result.returncode == 0, result.stderr
    assert not (evil / "MARKER").exists()
    assert target.read_text() == "not yours"
    assert not figure.is_symlink() and figure.read_bytes()[:4] == b"\x89PNG"
    assert "## gridrooms-fig1-a" in (grid_sweep / "report.md").read_text()


def test_a_copy_with_an_edited_fingerprint_field_is_still_a_duplicate(sweep):
    copy = _copy(sweep, "local-forged/seed-0")
    manifest = _manifest(copy)
    manifest["fingerprint"] = "0" * 16  # what a row pools on is recomputed, not this field
    (copy / "manifest.json").write_text(json.dumps(manifest))
    made = report.write(sweep)
    assert len(made.table) == 4
    assert _listed(made.markdown.read_text(), f"{TASK}/local-forged/seed-0", "duplicate of")


def test_linked_and_unlistable_folders_are_listed_not_dropped(sweep, tmp_path):
    outside = Path(shutil.copytree(sweep / TASK / "local", tmp_path / "elsewhere"))
    (sweep / TASK / "linked").symlink_to(outside, target_is_directory=True)
    markdown = report.write(sweep).markdown.read_text()
    assert _listed(markdown, f"{TASK}/linked", "a symbolic link to a folder (not followed)")


def test_csv_headers_from_metric_names_are_no_formulas(sweep):
    metrics = sweep / TASK / "local" / "seed-0" / "metrics.parquet"
    frame = pd.read_parquet(metrics)
    frame['=HYPERLINK("http://x","y")'] = 1.0
    frame.to_parquet(metrics)
    header = report.write(sweep).csv.read_text().splitlines()[0]
    assert not any(cell.strip('"').startswith("=") for cell in header.split(","))


def test_a_report_out_that_is_a_file_is_a_one_line_error(sweep, tmp_path):
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    with pytest.raises(SpecError, match="cannot write there"):
        report.write(sweep, a_file)


def test_a_tiers_purpose_is_printed_under_the_title(sweep):
    info = json.loads((sweep / "sweep.json").read_text())
    info["purpose"] = "regression *detection* only"
    (sweep / "sweep.json").write_text(json.dumps(info))
    head = report.write(sweep).markdown.read_text().split("## ", 1)[0]
    assert f"Tier smoke: {escape.markdown('regression *detection* only')}" in head
    info["purpose"] = ["not", "a", "string"]
    (sweep / "sweep.json").write_text(json.dumps(info))
    markdown = report.write(sweep).markdown.read_text()
    assert "Tier smoke:" not in markdown and "purpose is not a string" in markdown


def test_the_scenes_of_a_report_render_in_one_child_and_each_failure_is_its_own(tmp_path):
    from btbench.report_env import scenes

    wanted = {"pushbox": tmp_path / "a.png", "no-such-task": tmp_path / "b.png"}
    got = scenes(wanted)
    picture, why = got["no-such-task"]
    assert picture is None and not wanted["no-such-task"].exists()
    assert why.startswith("scene picture skipped") and "no-such-task" in why
    picture, why = got["pushbox"]  # drawn wherever offscreen rendering works
    assert (picture == wanted["pushbox"] and picture.stat().st_size > 0) or "skipped" in why
