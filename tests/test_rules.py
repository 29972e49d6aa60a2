"""Every built-in learned suite's smoke tier exercises every method's boundary rule (issue 25,
item 4): each configuration of a multi-region task pays some forward crossing by its rule while
a region learns (`boundary_rule_calls` in the manifest), so a chained plugin with another rule
gets other smoke results than vf-chained."""

import json
from pathlib import Path

import numpy as np
import pytest

from btbench import check, registry
from btbench.cli import main
from btbench.methods.vf_chained import VFChained
from btbench.sb3.budget import Budget
from btbench.sb3.train import train
from btbench.storage import complete_runs, read_manifest
from btbench.suite import builtin_suites
from btbench.suite import load as load_suite

# Where each built-in learned suite's smoke tier is run and checked with `check.rule_gaps`.
CHECKED = {
    "pushbox": "tests/test_sb3.py::test_smoke_tier_end_to_end_is_deterministic",
    "pushbox-sac": "tests/test_sac.py::test_smoke_tiers_of_the_sac_suites_end_to_end",
    "pushbox-gates": "tests/test_sac.py::test_smoke_tiers_of_the_sac_suites_end_to_end",
    "pointmaze": "tests/test_pointmaze.py::test_the_smoke_tier_of_the_pointmaze_suite_end_to_end",
    "metaworld": "tests/test_metaworld.py::test_smoke_tier_of_the_metaworld_suite_end_to_end",
    "pushbox-v1": __name__,
    "pushbox-gates-manual": __name__,
}


def test_every_learned_builtin_suite_is_checked_somewhere():
    learned = {name for name, path in builtin_suites().items() if load_suite(str(path)).learned}
    assert learned == set(CHECKED)
    for where in CHECKED.values():
        if "::" in where:
            file, test = where.split("::")
            assert f"def {test}(" in (Path(__file__).parents[1] / file).read_text(), where


@pytest.mark.parametrize("name", ["pushbox-v1", "pushbox-gates-manual"])
def test_smoke_tier_pays_crossings_by_every_methods_rule(name, tmp_path):
    out = tmp_path / name
    assert main(["run", name, "--tier", "smoke", "--out", str(out), "--workers", "2"]) == 0
    assert check.rule_gaps(out) == []
    chained = [r for r in complete_runs(out) if read_manifest(r)["config"]["method"] != "single"]
    assert chained and all(sum(read_manifest(r)["boundary_rule_calls"].values()) for r in chained)


class ShiftedVF(VFChained):
    """A chained plugin: vf-chained's boundary value plus one."""

    name = "shifted-vf"

    def boundary_value(self, completion_reward, next_value):
        return next_value() + 1.0


def test_a_chained_plugin_with_another_rule_gets_other_smoke_results():
    raw = load_suite("pushbox").tiers["smoke"]
    budget = Budget.from_dict({k: v for k, v in raw.items() if k != "seeds"})
    task = registry.task("pushbox")
    vf = train(task, VFChained(), (), budget, seed=0, progress=False)
    shifted = train(task, ShiftedVF(), (), budget, seed=0, progress=False)
    assert sum(vf.boundary_rule_calls.values()) > 0
    ours, theirs = vf.probes["values"].iloc[-1], shifted.probes["values"].iloc[-1]
    assert not np.allclose(ours, theirs)  # what the rule paid reached the learned values


def test_a_run_whose_hooks_never_ran_is_named(tmp_path):
    """A method's models that never learned, or transition controllers that never acted, make
    a smoke run as uninformative as an unpaid rule."""
    config = {"algorithm": "sac", "task": "pushbox", "method": "transition", "seed": 0}
    manifest = {
        "status": "complete",
        "config": config | {"configuration": "Transition (SAC)"},
        "boundary_rule_calls": {"move to": 12, "push": 0},
        "hook_calls": {"transition_model.update": 0},
        "transition_steps": {"into push": 0},
    }
    run = tmp_path / "pushbox" / "Transition_SAC" / "seed-0"
    run.mkdir(parents=True)
    (run / "manifest.json").write_text(json.dumps(manifest))
    (gap,) = check.rule_gaps(tmp_path)
    assert gap.endswith(
        "hooks of transition never exercised: transition_model.update, "
        "transition controllers (acted 0 steps)"
    )
    manifest["hook_calls"]["transition_model.update"] = 3
    manifest["transition_steps"]["into push"] = 40
    (run / "manifest.json").write_text(json.dumps(manifest))
    assert check.rule_gaps(tmp_path) == []
