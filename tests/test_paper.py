"""`btbench paper`: the committed paper/ is what the committed references generate (byte for
byte), every number of its tables is the report's, names from folders are escaped, and the PDF
builds without undefined references, citations or overfull boxes (where TeX is installed)."""

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.image  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from btbench import escape, paper, registry, report, report_env, report_input  # noqa: E402
from btbench.cli import main  # noqa: E402
from btbench.errors import SpecError  # noqa: E402

ROOT = Path(__file__).parents[1]
COMMITTED = ROOT / "paper"
REFERENCES = ROOT / "results" / "reference"
SMOKE = REFERENCES / "pushbox-smoke"
HAVE_TEX = shutil.which("latexmk") is not None and shutil.which("pdftoppm") is not None
NO_TEX = (
    "TeX is not installed (latexmk and pdftoppm: the Debian packages in .ci/tex-packages, "
    "`make tex` as root): the LaTeX build is not tested here"
)
EVIL = "a & b_% $x^2$ ~ #1 {}\\end{document} 😀"


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> Path:
    """`btbench paper` on the committed references, run once."""
    out = tmp_path_factory.mktemp("paper")
    old = Path.cwd()
    try:  # the default RESULT_DIRs are relative to the working directory
        os.chdir(ROOT)
        assert main(["paper", "--out", str(out)]) == 0
    finally:
        os.chdir(old)
    return out


def _files(folder: Path) -> dict[str, Path]:
    wanted = ("main.tex", "references.bib", "tables/*.tex", "figures/*.pdf")
    return {str(p.relative_to(folder)): p for pattern in wanted for p in folder.glob(pattern)}


def test_the_committed_paper_is_what_the_committed_references_generate(generated):
    made, committed = _files(generated), _files(COMMITTED)
    assert sorted(made) == sorted(committed), "regenerate it: make paper"
    for name in made:
        if name.endswith((".tex", ".bib")):
            assert made[name].read_bytes() == committed[name].read_bytes(), name
    setup = (generated / "tables" / "setup.tex").read_text()
    for used in paper.default_roots(REFERENCES):  # every reference with run folders, named
        assert f"\n{escape.latex(used.name)} & " in setup


def test_a_second_generation_is_byte_identical(tmp_path):
    paper.write([SMOKE], tmp_path / "first")
    paper.write([SMOKE], tmp_path / "again")
    first, again = _files(tmp_path / "first"), _files(tmp_path / "again")
    assert sorted(first) == sorted(again) and len(first) > 5
    for name, path in first.items():  # figures too: no creation date, seeded jitter and bands
        assert path.read_bytes() == again[name].read_bytes(), name


def _latex_cells(line: str) -> list[str]:
    return [c.strip() for c in re.split(r"(?<!\\)&", line.removesuffix(r"\\"))]


def test_every_table_ii_number_is_the_reports(generated):
    """The LaTeX Table II of each learned task holds the Markdown report's cells (the same
    rows computed once), unescaped back to text."""
    got = report_input.collect([paper.sweep_root(REFERENCES / "metaworld-nightly")], report.NEEDS)
    table = report.ordered(pd.DataFrame(got.rows), got.sweeps)
    checked = 0
    for task, rows in table.groupby("task"):
        loaded = registry.task(str(task))
        runs = report.env_runs(rows, got)
        results = report_env.env_results(
            str(task),
            runs,
            loaded.probe_layouts,
            loaded.paper_table,
            loaded.contrasts,
            step_scale=loaded.paper_steps_per_step,
        )
        markdown = [
            [c.strip() for c in line.split("|")[1:-1]]
            for line in report_env.table2_markdown(results)[2:]
            if line.startswith("| ") and not line.startswith("| (paper)")
        ]
        name = paper.file_name(f"metaworld-nightly-{task}")
        tex = (generated / "tables" / f"{name}-table2.tex").read_text()
        body = tex.split(r"\midrule", 1)[1].split(r"\bottomrule", 1)[0]
        latex = [_latex_cells(line) for line in body.strip().splitlines()]
        assert len(latex) == len(markdown) == len(results.rows)
        for ours, theirs in zip(latex, markdown, strict=True):
            plain = [c.replace("$-$", "-").replace(r"$\pm$", "±") for c in ours]
            assert plain[1:] == theirs[1:], (task, ours[0])
            checked += 1
    assert checked >= 20


def _hostile_copy(tmp_path: Path) -> Path:
    """pushbox-smoke with every configuration renamed to a string full of LaTeX markup."""
    copy = Path(shutil.copytree(SMOKE, tmp_path / "hostile-ref"))
    for k, manifest in enumerate(sorted(copy.glob("pushbox/*/seed-*/manifest.json"))):
        data = json.loads(manifest.read_text())
        data.pop("fingerprint", None)
        data["config"]["configuration"] = f"{EVIL} {k}"
        manifest.write_text(json.dumps(data))
    return copy


def test_names_from_a_folder_cannot_become_latex(tmp_path):
    made = paper.write([_hostile_copy(tmp_path)], tmp_path / "out")
    text = "\n".join(p.read_text() for p in [made.main, *made.tables])
    assert text.count(r"\end{document}") == 1  # main.tex's own
    assert EVIL not in text and escape.latex(EVIL) in text
    assert escape.latex(EVIL) == (
        r"a \& b\_\% \$x\textasciicircum{}2\$ \textasciitilde{} \#1 \{\}"
        r"\textbackslash{}end\{document\} U+1F600"
    )
    table = next(p for p in made.tables if p.name.endswith("table2.tex")).read_text()
    rows = [line for line in table.splitlines() if line.endswith(r"\\")]
    assert len({len(_latex_cells(line)) for line in rows}) == 1  # no cell split or merged
    if HAVE_TEX:
        built = paper.build_pdf(made.main)
        assert built.pages >= 2


def test_stale_files_of_an_earlier_generation_go_and_others_stay(tmp_path):
    out = tmp_path / "out"
    (out / "tables").mkdir(parents=True)
    (out / "figures").mkdir()
    (out / "tables" / "old.tex").write_text("old")
    (out / "figures" / "old.pdf").write_text("old")
    (out / "figures" / "notes.png").write_text("mine")
    (out / "README.md").write_text("mine")
    paper.write([SMOKE], out)
    assert not (out / "tables" / "old.tex").exists() and not (out / "figures" / "old.pdf").exists()
    assert (out / "figures" / "notes.png").exists() and (out / "README.md").read_text() == "mine"


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["paper", str(tmp_path / "absent"), "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err
    (tmp_path / "empty").mkdir()
    assert main(["paper", str(tmp_path / "empty"), "--out", str(tmp_path / "p")]) == 2
    assert "no finished runs" in capsys.readouterr().err
    twin = shutil.copytree(SMOKE, tmp_path / "elsewhere" / SMOKE.name)
    with pytest.raises(SpecError, match="share a name"):
        paper.write([SMOKE, twin], tmp_path / "p")


def test_tex_typesets_minus_signs_only_before_numbers():
    assert paper.tex("-0.07 ± 1.20") == r"$-$0.07 $\pm$ 1.20"
    assert paper.tex("[-5.8, +3]") == r"[$-$5.8, +3]"
    assert paper.tex("metaworld-push x-1") == "metaworld-push x-1"
    assert paper.file_name("pushbox-smoke/pushbox:rooms_v1.2") == "pushbox-smoke-pushbox-rooms-v1-2"


@pytest.mark.skipif(not HAVE_TEX, reason=NO_TEX)
def test_the_paper_builds_and_page_one_renders(generated, tmp_path):
    folder = Path(shutil.copytree(generated, tmp_path / "build"))
    built = paper.build_pdf(folder / "main.tex")  # raises on undefined refs, citations, overfull
    assert built.pdf.is_file() and built.pages >= 5
    bbl = (folder / "main.bbl").read_text()
    assert "Karta" in bbl and "Erskine" in bbl  # both papers cited and listed
    subprocess.run(
        ["pdftoppm", "-png", "-r", "60", "-f", "1", "-l", "1", "main.pdf", "page"],
        cwd=folder,
        check=True,
    )
    (first,) = folder.glob("page-*.png")  # page-1 or page-01, by the page count
    page = matplotlib.image.imread(first)
    assert page.shape[0] > page.shape[1] > 400  # a portrait page
    ink = (page[..., :3].mean(axis=2) < 0.5).mean()
    assert 0.01 < ink < 0.3, ink  # text on it, not a blank or black page
    assert not np.isnan(page).any()
