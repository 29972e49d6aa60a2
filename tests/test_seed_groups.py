"""Seed groups: cells that differ only in seed run together, each seed into its own run folder
(issue 20, item 2)."""

import faulthandler
import os
import signal
import sys
import tomllib
from pathlib import Path

import pytest

from btbench import runner, suite
from btbench.cli import main
from btbench.errors import SpecError
from btbench.sb3.train import TrainingDiverged
from btbench.storage import complete_runs, read_manifest

# A push-box suite small enough to train in a few seconds per seed.
TINY = """name = "tiny"
tasks = ["pushbox"]
seeds = SEEDS
[tiers.smoke]
steps = 64
n_envs = 2
n_steps = 8
checkpoints = 1
eval_episodes = 2
[[configuration]]
method = "local"
"""


def _suite(tmp_path: Path, seeds: list[int]) -> Path:
    path = tmp_path / f"tiny-{len(seeds)}.toml"
    path.write_text(TINY.replace("SEEDS", str(seeds)))
    return path


def _labels(groups: list[list[suite.Cell]]) -> list[tuple[str, str, list[int]]]:
    return [(g[0].task, g[0].configuration.name, [c.seed for c in g]) for g in groups]


def test_cells_that_differ_only_in_seed_share_a_group_of_at_most_k():
    text = TINY.replace("SEEDS", "[0, 1, 2, 3, 4]").replace(
        '["pushbox"]', '["pushbox", "pushbox-gates", "gridrooms-fig1-a"]'
    )
    text += '[[configuration]]\nname = "again"\nmethod = "local"\n'  # same settings, own name
    text += '[[configuration]]\nmethod = "vf-chained"\nsweep = { refine_next = [false, true] }\n'
    text += 'tasks = ["pushbox", "pushbox-gates"]\n'
    cells = suite.parse(tomllib.loads(text)).cells("smoke")
    configs = ["local", "again", "vf-chained refine_next=False", "vf-chained refine_next=True"]
    seeds = [0, 1, 2, 3, 4]
    learned = [(t, c, seeds) for t in ("pushbox", "pushbox-gates") for c in configs]
    exact = [("gridrooms-fig1-a", c, [s]) for c in configs[:2] for s in seeds]  # no group function
    assert _labels(runner.seed_groups(cells)) == learned + exact
    for group in runner.seed_groups(cells):  # one task, configuration and tier: only seeds differ
        assert len({repr((c.task, c.configuration, c.tier, c.budget)) for c in group}) == 1
    by_two = _labels(runner.seed_groups(cells, 2))
    assert by_two[:4] == [("pushbox", "local", s) for s in ([0, 1], [2, 3], [4])] + [
        ("pushbox", "again", [0, 1])
    ]
    assert len(by_two) == 8 * 3 + 10
    assert all(len(g) == 1 for g in runner.seed_groups(cells, 1))
    with pytest.raises(SpecError, match="--seed-batch must be at least 1, got 0"):
        runner.seed_groups(cells, 0)


def test_manifests_record_the_batch_and_a_group_resumes_its_unfinished_seeds(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(_suite(tmp_path, [0])), "--out", str(out), "--workers", "1"]) == 0
    first = read_manifest(out / "pushbox" / "local" / "seed-0")
    assert first["seed_batch"] == [0]
    capsys.readouterr()
    # Seeds 1 and 2 join: the finished seed 0 is skipped, the others run as one group.
    path = _suite(tmp_path, [0, 1, 2])
    assert main(["run", str(path), "--out", str(out), "--workers", "2"]) == 0
    assert "2 completed now, 1 already complete, 0 failed" in capsys.readouterr().out
    runs = {p.name: read_manifest(p) for p in complete_runs(out)}
    assert runs["seed-0"] == first
    assert [runs[f"seed-{s}"]["seed_batch"] for s in (1, 2)] == [[1, 2], [1, 2]]
    assert runs["seed-1"]["machine"]["pid"] == runs["seed-2"]["machine"]["pid"]  # one worker
    cells = suite.load(str(path)).cells("smoke")
    assert [runs[f"seed-{c.seed}"]["fingerprint"] for c in cells] == [c.fingerprint for c in cells]


def test_a_seed_that_fails_fails_alone_and_a_group_error_fails_every_seed(tmp_path, monkeypatch):
    cells = suite.load(str(_suite(tmp_path, [0, 1, 2]))).cells("smoke")
    real = runner.GROUP_BACKENDS["sb3"]

    def diverge_on_seed_1(task, method, cells, folders, save_models):
        out = real(task, method, cells, folders, save_models)
        return [
            TrainingDiverged("region 'push' at step 8") if c.seed == 1 else o
            for c, o in zip(cells, out, strict=True)
        ]

    monkeypatch.setitem(runner.GROUP_BACKENDS, "sb3", diverge_on_seed_1)
    dirs = [tmp_path / "one" / f"seed-{c.seed}" for c in cells]
    results = runner.execute_group(cells, dirs)
    assert [r.status for r in results] == ["complete", "failed", "complete"]
    failed = read_manifest(dirs[1])
    assert failed["error"] == "TrainingDiverged: region 'push' at step 8"
    assert failed["seed_batch"] == [0, 1, 2] and "TrainingDiverged" in failed["traceback"]
    assert (dirs[0] / "episodes.parquet").exists() and (dirs[2] / "episodes.parquet").exists()

    def broken(task, method, cells, folders, save_models):
        raise RuntimeError("out of memory")

    monkeypatch.setitem(runner.GROUP_BACKENDS, "sb3", broken)
    dirs = [tmp_path / "all" / f"seed-{c.seed}" for c in cells]
    results = runner.execute_group(cells, dirs)
    assert [r.error for r in results] == ["RuntimeError: out of memory"] * 3
    assert [read_manifest(d)["status"] for d in dirs] == ["failed"] * 3


def test_a_crashed_worker_fails_its_groups_unpublished_runs(tmp_path, monkeypatch, capsys):
    def crash(task, method, cells, folders, save_models):
        faulthandler.disable()  # pytest's, inherited by the fork: no dump on the console
        os.kill(os.getpid(), signal.SIGSEGV)

    monkeypatch.setitem(runner.GROUP_BACKENDS, "sb3", crash)  # inherited by the fork
    path, out = _suite(tmp_path, [0, 1]), tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--workers", "1"]) == 1
    err = capsys.readouterr().err
    assert err.count("RunCrashed: the run's process died (signal SIGSEGV)") == 2
    for seed in (0, 1):
        manifest = read_manifest(out / "pushbox" / "local" / f"seed-{seed}")
        assert manifest["status"] == "failed" and manifest["seed_batch"] == [0, 1]


def _rejected(capsys, argv: list[str], out: Path) -> str:
    """The one line a bad command line prints (exit status 2, nothing written)."""
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's own checks
        code = exit_.code
    assert code == 2
    assert not out.exists()
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_bad_run_options_exit_2_with_one_line(tmp_path, capsys, monkeypatch):
    path, out = _suite(tmp_path, [0]), tmp_path / "out"
    run = ["run", str(path), "--out", str(out)]
    for bad in ("0", "-1", "two"):
        line = _rejected(capsys, [*run, "--seed-batch", bad], out)
        assert "--seed-batch: must be an integer >= 1" in line
    assert "invalid choice: 'dask'" in _rejected(capsys, [*run, "--executor", "dask"], out)
    line = _rejected(capsys, [*run, "--address", "10.0.0.1:6379"], out)
    assert (
        line
        == "btbench: error: --address '10.0.0.1:6379' needs --executor ray (it names a Ray cluster)"
    )
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    line = _rejected(capsys, [*run, "--executor", "ray"], out)
    assert line == 'btbench: error: --executor ray needs Ray: pip install -e ".[ray]"'
