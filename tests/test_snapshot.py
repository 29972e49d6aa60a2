"""Training snapshots (btbench.sb3.snapshot): a seed group killed in mid-training resumes from
its last snapshot and ends bitwise as the run that was never stopped; a snapshot of other
settings, or one not signed here, is not loaded."""

import faulthandler
import os
import signal

import numpy as np
import pandas as pd
import pytest

from btbench import registry
from btbench.cli import main
from btbench.sb3 import stream as stream_module
from btbench.sb3.snapshot import Snapshots
from btbench.sb3.train import Budget, train_group
from btbench.storage import read_manifest

PPO = {"steps": 1024, "n_envs": 4, "n_steps": 64, "checkpoints": 4, "ppo": {"batch_size": 64}}
SAC = {
    "steps": 512,
    "n_envs": 4,
    "n_steps": 32,
    "checkpoints": 2,
    "sac": {"learning_starts": 128, "utd": 0.25, "batch_size": 32, "value_samples": 2},
}
# A sweep of one seed group (seeds 0 and 1) in 8 chunks of 16 env steps.
TINY = """name = "tiny"
tasks = ["pushbox-v1"]
seeds = [0, 1]
[tiers.smoke]
steps = 64
n_envs = 2
n_steps = 8
checkpoints = 2
eval_episodes = 4
[[configuration]]
method = "local"
"""


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("BTBENCH_CACHE", str(tmp_path / "cache"))  # the signing key's folder


class Killed(Exception):
    """Stands for the SIGKILL of a run in mid-training."""


def run(method, budget, algorithm="ppo", given=(), snapshots=None, seeds=(3, 5), task="pushbox-v1"):
    task = registry.task(task)
    rules = registry.method_class(method)()
    budget = Budget.from_dict(budget)
    return train_group(task, rules, given, budget, list(seeds), False, algorithm, snapshots)


def kill_after(monkeypatch, chunks: int) -> None:
    """The stream raises Killed at its `chunks`-th chunk (counted over every stage)."""
    collect = stream_module.SharedStream.collect
    calls = []

    def dying(self, n_steps):
        calls.append(1)
        if len(calls) == chunks:
            raise Killed
        return collect(self, n_steps)

    monkeypatch.setattr(stream_module.SharedStream, "collect", dying)


def assert_identical(a, b, task="pushbox-v1") -> None:
    for name in ("curves", "episodes"):
        assert len(getattr(a, name)) > 0
        pd.testing.assert_frame_equal(getattr(a, name), getattr(b, name), check_exact=True)
    assert a.env_steps == b.env_steps
    for x, y in zip(a.probes["values"], b.probes["values"], strict=True):
        np.testing.assert_array_equal(x, y)
    probe = registry.task(task).probe_observations()[:64]
    for region in a.controllers:
        acts = [t.controllers[region].act(probe, deterministic=True)[0] for t in (a, b)]
        np.testing.assert_array_equal(*acts)
    assert a.transits.keys() == b.transits.keys() and a.transit_steps == b.transit_steps
    for boundary in a.transits:
        acts = [t.transits[boundary].act(probe, deterministic=True)[0] for t in (a, b)]
        np.testing.assert_array_equal(*acts)


@pytest.mark.parametrize(
    ("method", "budget", "algorithm", "given", "kill", "task"),
    [
        ("local", PPO, "ppo", (), 5, "pushbox-v1"),
        ("vf-chained", PPO, "ppo", ("push-manual",), 7, "pushbox-v1"),  # its second stage
        ("cooperative-critic", SAC, "sac", (), 6, "pushbox-v1"),
        ("cooperative-critic", SAC, "sac", (), 6, "pointmaze:fig1-a"),
        ("tstar", PPO, "ppo", ("push-manual",), 5, "pushbox-v1"),  # its discriminators too
        ("transition", SAC, "sac", (), 5, "pushbox-v1"),  # its controllers, runs and models
    ],
)
def test_a_killed_group_resumes_bitwise(
    tmp_path, monkeypatch, method, budget, algorithm, given, kill, task
):
    uninterrupted = run(method, budget, algorithm, given, task=task)
    snapshots = Snapshots(tmp_path / "group.pkl", "key", every_seconds=0.0)
    with monkeypatch.context() as patch:
        kill_after(patch, kill)
        with pytest.raises(Killed):
            run(method, budget, algorithm, given, snapshots, task=task)
    assert snapshots.path.exists()
    resumed = run(method, budget, algorithm, given, Snapshots(snapshots.path, "key"), task=task)
    for a, b in zip(resumed, uninterrupted, strict=True):
        assert a.resumed == [(kill - 1) * budget["n_envs"] * budget["n_steps"]]
        assert_identical(a, b, task)


def test_a_snapshot_of_other_settings_or_not_signed_here_is_not_loaded(tmp_path, capsys):
    path = tmp_path / "group.pkl"
    Snapshots(path, "settings A").save({"state": 1}, {})
    assert Snapshots(path, "settings A").load({}) == {"state": 1}
    assert Snapshots(path, "settings B").load({}) is None
    assert "of other settings, seeds or commit" in capsys.readouterr().err
    data = bytearray(path.read_bytes())
    data[-1] ^= 1  # altered, or signed with another machine's key
    path.write_bytes(bytes(data))
    assert Snapshots(path, "settings A").load({}) is None
    assert "not signed on this machine" in capsys.readouterr().err


def test_a_sweep_whose_worker_was_killed_resumes_its_group_from_the_snapshot(
    tmp_path, monkeypatch, capsys
):
    """Through `btbench run`: the worker dies by SIGKILL in mid-training, the rerun resumes the
    group from its snapshot (the manifests say at which step), its tables are those of a sweep
    never stopped, and the snapshot is gone once the group is done."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    monkeypatch.setenv("BTBENCH_SNAPSHOT_SECONDS", "0")
    assert main(["run", str(path), "--out", str(tmp_path / "whole"), "--workers", "1"]) == 0
    killed = tmp_path / "killed"
    with monkeypatch.context() as patch:
        collect = stream_module.SharedStream.collect
        calls = []

        def dying(self, n_steps):  # inherited by the worker's fork
            calls.append(1)
            if len(calls) == 5:
                faulthandler.disable()
                os.kill(os.getpid(), signal.SIGKILL)
            return collect(self, n_steps)

        patch.setattr(stream_module.SharedStream, "collect", dying)
        assert main(["run", str(path), "--out", str(killed), "--workers", "1"]) == 1
    group = killed / "pushbox-v1" / "local"
    assert [p.name for p in (group / ".snapshots").iterdir()] == ["seeds-0-1.pkl"]
    assert main(["run", str(path), "--out", str(killed), "--workers", "1"]) == 0
    assert "2 completed now" in capsys.readouterr().out
    assert not list((group / ".snapshots").iterdir())
    for seed in (0, 1):
        run = group / f"seed-{seed}"
        assert read_manifest(run)["resumed_at_steps"] == [4 * 16]
        assert read_manifest(tmp_path / "whole" / run.relative_to(killed))["resumed_at_steps"] == []
        for table in ("episodes", "curves", "training_episodes"):
            a = pd.read_parquet(run / f"{table}.parquet")
            b = pd.read_parquet(tmp_path / "whole" / run.relative_to(killed) / f"{table}.parquet")
            pd.testing.assert_frame_equal(a, b, check_exact=True)
