"""A third-party plugin package, registered only through entry points, runs like a built-in."""

import subprocess
import sys
import textwrap

import pandas as pd

PLUGIN = '''
import dataclasses

from btbench.method import Method, param
from btbench.tasks.gridrooms import fig1_a


@dataclasses.dataclass(frozen=True)
class BonusParams:
    bonus: float = param(0.0, "added to the local completion reward")


class BonusLocal(Method):
    """Local, plus a constant bonus on every forward crossing."""

    name = "bonus-local"
    Params = BonusParams

    def boundary_value(self, completion_reward, next_value):
        return completion_reward + self.params.bonus


def reversed_fig1():
    task = fig1_a()
    return dataclasses.replace(task, name="reversed", region_order=task.region_order[::-1])
'''


def _btbench(env, *args):
    cmd = [sys.executable, "-m", "btbench.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env)


def test_plugin_method_and_task_from_another_package(tmp_path, plugin_package):
    env = plugin_package(
        "myplugin",
        PLUGIN,
        "[btbench.methods]\nbonus-local = myplugin:BonusLocal\n\n"
        "[btbench.tasks]\nreversed-fig1 = myplugin:reversed_fig1\n",
    )
    listing = _btbench(env, "list").stdout
    assert "bonus-local" in listing and "bonus (float, default 0.0)" in listing
    assert "reversed-fig1" in listing
    suite = tmp_path / "plugin.toml"
    suite.write_text(
        textwrap.dedent(
            """
            name = "plugin"
            tasks = ["gridrooms-fig1-a", "reversed-fig1"]
            [[configuration]]
            method = "bonus-local"
            params = { bonus = 3.0 }
            [[configuration]]
            method = "vf-chained"
            tasks = ["gridrooms-fig1-a"]
            """
        )
    )
    out = tmp_path / "out"
    result = _btbench(env, "run", str(suite), "--out", str(out), "--workers", "1")
    # The reversed region order violates Lemma 3: that run fails, is recorded, and exits 1.
    assert result.returncode == 1
    assert "reversed-fig1/bonus-local/seed-0: RegionOrderError" in result.stderr
    assert "3 runs: 2 completed now, 0 already complete, 1 failed" in result.stdout
    report = _btbench(env, "report", str(out))
    assert report.returncode == 0, report.stderr
    table = pd.read_csv(out / "report.csv")
    # The label carries the parameter that differs from the default.
    assert sorted(table["configuration"]) == ["bonus-local [bonus=3.0]", "vf-chained"]
    # A constant bonus does not change local's choices: the same return as local.
    bonus = table[table["method"] == "bonus-local"]["expected_return"].item()
    assert abs(bonus - (-11 - 1 / 3)) < 1e-9
