"""The Ray executor: the same tables as the local one, resume after the driver dies (issue 20,
item 3). Skipped without the `ray` extra."""

import logging
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from btbench import runner, suite
from btbench.cli import main
from btbench.storage import complete_runs, read_manifest

ray = pytest.importorskip("ray")

# 16 small exact runs (about 0.3 s each): long enough to kill the driver midway.
ETAS = """name = "etas"
tasks = ["gridrooms-fig1-a"]
seeds = [0, 1]
[[configuration]]
name = "ccp"
method = "cooperative-critic"
sweep = { eta = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0] }
[[configuration]]
method = "local"
[[configuration]]
method = "vf-chained"
"""


@pytest.fixture(scope="module")
def cluster() -> str:
    """A local Ray instance of two CPUs for the whole module (a sweep reuses the connected
    driver); its address, for drivers in other processes."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def _timeless(out: Path) -> dict[str, pd.DataFrame]:
    """Every run's tables, without the columns that time the run."""
    tables = {}
    for path in sorted(out.rglob("*.parquet")):
        frame = pd.read_parquet(path)
        tables[str(path.relative_to(out))] = frame[[c for c in frame if "seconds" not in c]]
    return tables


@pytest.mark.parametrize("name", ["gridrooms", "pushbox"])
def test_ray_gives_the_tables_of_the_local_executor(tmp_path, cluster, name):
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert main(["run", name, "--out", str(local), "--workers", "2"]) == 0
    assert main(["run", name, "--out", str(on_ray), "--executor", "ray"]) == 0
    expected, got = _timeless(local), _timeless(on_ray)
    assert got.keys() == expected.keys() and len(got) >= 2 * len(complete_runs(local))
    for table, frame in expected.items():
        pd.testing.assert_frame_equal(got[table], frame, check_exact=True, obj=table)


def _claims_free(out: Path, cells: list[suite.Cell], timeout: float = 30.0) -> bool:
    """Whether every cell's claim can be taken (the tasks of a dead driver have ended)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        claims = [runner.Claim(out, c) for c in cells]
        free = all([claim.acquire() for claim in claims])
        for claim in claims:
            claim.release()
        if free:
            return True
        time.sleep(0.1)
    return False


def test_a_killed_driver_resumes_without_redoing_finished_runs(tmp_path, cluster, capsys):
    out, path = tmp_path / "out", tmp_path / "etas.toml"
    path.write_text(ETAS)
    cells = suite.load(str(path)).cells("smoke")
    argv = ["run", str(path), "--out", str(out), "--executor", "ray"]
    cmd = [sys.executable, "-m", "btbench.cli", *argv, "--address", cluster]
    driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # Generous: the loop ends at the first finished run (a loaded machine took over 60 s).
    deadline = time.monotonic() + 300
    while not complete_runs(out) and time.monotonic() < deadline:
        time.sleep(0.02)
    driver.kill()
    driver.wait()
    assert _claims_free(out, cells)  # the dead driver's tasks have ended (Ray cancels them)
    finished = {p: read_manifest(p)["timings"]["started"] for p in complete_runs(out)}
    assert 1 <= len(finished) < len(cells)
    capsys.readouterr()
    assert main(argv) == 0
    summary = f"{len(cells) - len(finished)} completed now, {len(finished)} already complete"
    assert f"{summary}, 0 failed" in capsys.readouterr().out
    assert len(complete_runs(out)) == len(cells) and not list(out.rglob("*.partial"))
    assert all(read_manifest(p)["timings"]["started"] == s for p, s in finished.items())


def test_an_address_where_no_cluster_answers_is_one_line(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["run", "gridrooms", "--out", str(out), "--executor", "ray", "--address", "127.0.0.1:1"]
    assert main(argv) == 2
    line = capsys.readouterr().err.strip()
    assert line.startswith("btbench: error: --address '127.0.0.1:1': no Ray cluster answers (")
    assert "\n" not in line and not out.exists()
