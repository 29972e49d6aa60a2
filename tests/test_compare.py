"""`btbench compare` (issue 24 item 1): verdicts of a candidate against a committed reference."""

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from btbench.cli import main

REFERENCES = Path(__file__).resolve().parents[1] / "results" / "reference"
PUSH = REFERENCES / "metaworld-nightly" / "runs" / "metaworld-push"  # 8 configurations, 3 seeds
FIG1 = REFERENCES / "gridrooms" / "runs" / "gridrooms-fig1-a"


def copy(source: Path, dest: Path) -> Path:
    shutil.copytree(source, dest / source.name)
    return dest


def edit_episodes(root: Path, configuration: str, edit) -> None:
    for path in sorted((root / PUSH.name / configuration).glob("seed-*/episodes.parquet")):
        path.chmod(0o644)
        frame = pd.read_parquet(path)
        edit(frame).to_parquet(path, index=False)


def compare(tmp_path, capsys, reference: Path, candidate: Path) -> tuple[int, str, str, dict]:
    out = tmp_path / "verdict"
    code = main(["compare", str(reference), str(candidate), "--out", str(out)])
    captured = capsys.readouterr()
    verdict = json.loads((out / "verdict.json").read_text()) if code != 2 else {}
    return code, captured.out, captured.err, verdict


def test_a_reference_against_itself_has_no_regression(tmp_path, capsys):
    ref = copy(PUSH, tmp_path / "ref")
    code, out, _, verdict = compare(tmp_path, capsys, ref, ref)
    assert code == 0
    # 8 configurations x (success rate, reward), and the VF distance of the 7 that are not single
    assert len(verdict["verdicts"]) == 8 * 2 + 7
    assert {v["verdict"] for v in verdict["verdicts"]} == {"no detectable change"}
    assert all("Delta +0, " in v["test"] for v in verdict["verdicts"])  # as measured: none
    assert "0 regression(s) in 23 verdicts" in out


def test_successes_lowered_by_10_points_in_one_configuration_are_a_regression(tmp_path, capsys):
    ref, cand = copy(PUSH, tmp_path / "ref"), copy(PUSH, tmp_path / "cand")
    rng = np.random.default_rng(0)

    def lower(frame: pd.DataFrame) -> pd.DataFrame:
        won = np.flatnonzero(frame["success"].to_numpy())
        lost = rng.choice(won, size=round(0.10 * len(frame)), replace=False)
        frame.loc[lost, "success"] = False
        return frame

    edit_episodes(cand, "Local_+_Degraded", lower)
    code, _, err, verdict = compare(tmp_path, capsys, ref, cand)
    assert code == 1
    regressions = [v for v in verdict["verdicts"] if v["verdict"] == "regression"]
    assert [(v["configuration"], v["metric"]) for v in regressions] == [
        ("Local + Degraded", "success rate")
    ]
    assert "regression: metaworld-push / Local + Degraded / success rate" in err
    assert "3 seeds [0, 1, 2], episodes 1500 vs 1500" in regressions[0]["test"]
    assert "Delta -0.1, " in regressions[0]["test"]  # 10 points, as lowered


def test_value_estimates_moved_away_from_singles_are_a_vf_regression(tmp_path, capsys):
    ref, cand = copy(PUSH, tmp_path / "ref"), copy(PUSH, tmp_path / "cand")
    for path in sorted((cand / PUSH.name / "VF_SAC").glob("seed-*/probes.parquet")):
        path.chmod(0o644)
        probes = pd.read_parquet(path)
        probes["values"] = [np.asarray(v) + 0.5 for v in probes["values"]]
        probes.to_parquet(path, index=False)
    code, _, _, verdict = compare(tmp_path, capsys, ref, cand)
    assert code == 1
    regressions = [v for v in verdict["verdicts"] if v["verdict"] == "regression"]
    assert [(v["configuration"], v["metric"]) for v in regressions] == [
        ("VF (SAC)", "VF distance to single")
    ]
    assert "20 layouts" in regressions[0]["test"]


def test_seed_noise_alone_is_no_regression(tmp_path, capsys):
    ref, cand = copy(PUSH, tmp_path / "ref"), copy(PUSH, tmp_path / "cand")
    rng = np.random.default_rng(1)
    for configuration in sorted(p.name for p in (cand / PUSH.name).iterdir()):
        edit_episodes(
            cand,
            configuration,
            lambda f: f.iloc[rng.integers(len(f), size=len(f))].reset_index(drop=True),
        )
    code, _, _, verdict = compare(tmp_path, capsys, ref, cand)
    assert code == 0
    assert "regression" not in {v["verdict"] for v in verdict["verdicts"]}


def test_a_tabular_value_changed_by_1e_6_is_a_regression(tmp_path, capsys):
    ref, cand = copy(FIG1, tmp_path / "ref"), copy(FIG1, tmp_path / "cand")
    path = cand / FIG1.name / "local" / "seed-0" / "values.parquet"
    path.chmod(0o644)
    values = pd.read_parquet(path)
    values.loc[3, "v_config"] += 1e-6
    values.to_parquet(path, index=False)
    code, _, err, verdict = compare(tmp_path, capsys, ref, cand)
    assert code == 1
    regressions = [v for v in verdict["verdicts"] if v["verdict"] == "regression"]
    assert [(v["configuration"], v["metric"]) for v in regressions] == [("local", "state values")]
    assert "largest change of a state's V_config 1e-06" in err


def test_nothing_comparable_or_different_tiers_exit_2(tmp_path, capsys):
    ref, cand = copy(PUSH / "Local_SAC", tmp_path / "ref"), copy(PUSH / "VF_SAC", tmp_path / "c")
    assert main(["compare", str(ref), str(cand)]) == 2
    assert "nothing comparable" in capsys.readouterr().err
    ref = copy(PUSH, tmp_path / "whole")
    other = copy(PUSH, tmp_path / "other")
    for path in (other / PUSH.name).rglob("manifest.json"):
        path.chmod(0o644)
        manifest = json.loads(path.read_text())
        manifest["config"]["tier"] = "paper"
        path.write_text(json.dumps(manifest))
    assert main(["compare", str(ref), str(other)]) == 2
    assert "different tiers" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["success=0.1", "success rate=lots"])
def test_a_bad_minimum_effect_is_one_clear_error(tmp_path, capsys, bad):
    ref = copy(PUSH, tmp_path / "ref")
    assert main(["compare", str(ref), str(ref), "--min-effect", bad]) == 2
    assert "--min-effect" in capsys.readouterr().err


def test_nightly_on_gridrooms_against_the_committed_reference(tmp_path, capsys):
    out = tmp_path / "nightly"
    argv = ["nightly", "gridrooms", "--tier", "smoke", "--out", str(out), "--workers", "2"]
    assert main([*argv, "--references", str(REFERENCES)]) == 0
    said = capsys.readouterr().out
    assert "gridrooms [smoke]: 0 regression(s) in 584 verdicts" in said
    assert (out / "gridrooms-smoke" / "report.md").is_file()
    assert "0 regression(s)" in (out / "gridrooms-smoke" / "verdict.md").read_text()


TINY = """name = "tiny"
tasks = ["pushbox"]
seeds = [0, 1]
[tiers.smoke]
steps = 256
n_envs = 4
n_steps = 16
checkpoints = 1
eval_episodes = 20
[[configuration]]
method = "local"
"""


def test_nightly_on_a_learned_suite_against_its_smoke_reference(tmp_path, capsys):
    """The reference made here by `btbench run` (same machine, same results); a suite without a
    reference is one clear error."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    refs = tmp_path / "refs"
    assert main(["run", str(path), "--out", str(refs / "tiny-smoke"), "--workers", "1"]) == 0
    out = tmp_path / "nightly"
    argv = ["nightly", str(path), "--tier", "smoke", "--out", str(out), "--workers", "1"]
    assert main([*argv, "--references", str(refs)]) == 0
    assert "tiny [smoke]: 0 regression(s) in 2 verdicts" in capsys.readouterr().out
    verdict = json.loads((out / "tiny-smoke" / "verdict.json").read_text())
    assert {v["verdict"] for v in verdict["verdicts"]} == {"no detectable change"}
    assert main([*argv, "--references", str(tmp_path / "none")]) == 2
    assert "no reference for tiny at tier smoke" in capsys.readouterr().err
    (tmp_path / "reports" / "tiny-smoke").mkdir(parents=True)  # a report without run folders
    assert main([*argv, "--references", str(tmp_path / "reports")]) == 2
    assert "no finished run folders" in capsys.readouterr().err
    assert main(["nightly", "--tier", "paper", "--references", str(tmp_path / "none")]) == 2
    assert "no built-in suite has a reference with run folders" in capsys.readouterr().err


def _benchmark_json(path: Path, raw: float, batched: float) -> Path:
    extra = {"raw mj_step": raw, "batched x16": batched, "batched overhead %": 7.0}
    path.write_text(json.dumps({"benchmarks": [{"name": "test_env", "extra_info": extra}]}))
    return path


def test_benchmark_rates_compare_as_ratios_to_the_raw_baseline_of_their_own_run(tmp_path, capsys):
    ref = _benchmark_json(tmp_path / "ref.json", 1000.0, 500.0)
    faster_machine = _benchmark_json(tmp_path / "same.json", 2000.0, 980.0)  # -2%: the same
    assert main(["compare", str(ref), str(faster_machine)]) == 0
    slower_code = _benchmark_json(tmp_path / "slow.json", 2000.0, 850.0)  # ratio -15%
    assert main(["compare", str(ref), str(slower_code)]) == 1
    err = capsys.readouterr().err
    assert "regression: benchmarks / test_env / batched x16 / raw mj_step" in err
    assert "-15.0%" in err
    (tmp_path / "bad.json").write_text("{}")
    assert main(["compare", str(ref), str(tmp_path / "bad.json")]) == 2
    assert "not a pytest-benchmark JSON file" in capsys.readouterr().err
