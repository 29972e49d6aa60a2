"""Fair comparisons (issue 21): contrasts found by the task's rules, paired by seed and layout,
equal budgets checked and planned, rows named by what they ran, calibration seeds held out."""

import pandas as pd
import pytest

from btbench import contrasts, registry, report_env, suite
from btbench.errors import SpecError
from btbench.report_input import _display_name
from btbench.sb3.budget import Budget
from btbench.sb3.train import plan


def _episodes(success: list[bool], reward: float = 0.0) -> pd.DataFrame:
    n = len(success)
    return pd.DataFrame(
        {
            "episode": range(n),
            "seed": [1_000_000 + k for k in range(n)],  # the evaluation layouts
            "success": success,
            "failure": [not s for s in success],
            "accumulated_reward": [reward + float(s) for s in success],
            "length": [10] * n,
        }
    )


def _config(label, method, success_rate, given=(), steps=1000.0, seeds=6):
    seeds = {s: _episodes([k < success_rate * 10 for k in range(10)]) for s in range(seeds)}
    return contrasts.Config(label, method, tuple(given), "sac", "nightly", seeds, steps)


def test_rules_pair_configurations_with_the_same_given_controllers():
    configs = [
        _config("VF", "vf-chained", 0.5),
        _config("VF + Manual", "vf-chained", 0.5, given=["manual"]),
        _config("Local", "local", 0.4),
        _config("Local + Manual", "local", 0.4, given=["manual"]),
        _config("CCP eta=0.5", "cooperative-critic", 0.2),
        _config("CCP eta=0.75", "cooperative-critic", 0.3),
        _config("Single", "single", 0.1),
    ]
    found = {
        (a.label, b.label, why) for a, b, why in contrasts.pairs(configs, contrasts.DEFAULT_RULES)
    }
    assert found == {
        ("VF", "Local", "vf-chained - local"),
        ("VF + Manual", "Local + Manual", "vf-chained - local"),
        ("VF", "CCP eta=0.75", "vf-chained - best cooperative-critic"),  # the better eta
        ("VF", "Single", "vf-chained - single"),
    }
    named = contrasts.pairs(configs, (), [("Local", "Single"), ("Local", "absent")])
    assert [(a.label, b.label, why) for a, b, why in named] == [("Local", "Single", "suite")]
    with pytest.raises(ValueError, match="not of the form"):
        contrasts.parse_rule("vf-chained versus local")


def test_contrast_pairs_seeds_and_layouts():
    # A wins layouts 0-5 on every seed, B 0-3: +20 points on each seed, so the paired interval
    # is the point +20 and the verdict "better".
    a = _config("A", "vf-chained", 0.6)
    b = _config("B", "local", 0.4)
    rows = contrasts.rows([a, b], ["vf-chained - local"])
    success = next(r for r in rows if r.metric == "success %")
    assert success.contrast.difference == pytest.approx(20.0)
    assert (success.contrast.low, success.contrast.high) == pytest.approx((20.0, 20.0))
    assert success.contrast.verdict == "better" and success.contrast.unit == "seeds"
    assert success.budget_gap == 0.0
    # Only the layouts both ran are paired: B's table lacks the layouts A won beyond B's.
    short = dict(b.episodes)
    short[0] = short[0].iloc[:5]
    x, y, seeds = contrasts.paired_scores(
        a, contrasts.Config(**{**b.__dict__, "episodes": short}), "success"
    )
    assert x.shape == y.shape == (6, 5) and seeds == list(range(6))


def _run(config, method, success_rate, env_steps, seed=0):
    tables = {
        "episodes": _episodes([k < success_rate * 10 for k in range(10)]),
        "metrics": pd.DataFrame([{"env_steps": env_steps}]),
    }
    return report_env.Run(config, method, (), seed, tables, "sac", {}, "nightly")


def test_the_report_flags_a_contrast_on_unequal_totals(tmp_path):
    equal = [_run("VF", "vf-chained", 0.6, 2000.0), _run("Local", "local", 0.4, 2000.0)]
    lines, figure = report_env.contrast_section(
        "t", equal, ("vf-chained - local",), [], tmp_path / "a.png"
    )
    assert "unequal" not in "\n".join(lines) and figure.exists()
    unequal = [_run("VF", "vf-chained", 0.6, 3000.0), _run("Local", "local", 0.4, 2000.0)]
    lines, _ = report_env.contrast_section(
        "t", unequal, ("vf-chained - local",), [], tmp_path / "b.png"
    )
    text = "\n".join(lines)
    assert "**unequal: 33.3% apart**" in text and "also measures the extra experience" in text


def test_the_report_warns_about_calibration_seeds_and_shows_what_ran():
    runs = [_run("VF", "vf-chained", 0.6, 2000.0, seed=s) for s in (0, 100, 101)]
    text = "\n".join(report_env.identities(runs, {0, 1, 2}))
    assert "| VF | vf-chained | defaults | none | sac | nightly | 0, 100, 101 | 2,000 |" in text
    assert "Warning: seeds 0 of these rows are calibration seeds" in text
    assert "Warning" not in "\n".join(report_env.identities(runs[1:], {0, 1, 2}))


@pytest.mark.parametrize(
    ("name", "method", "params", "shown"),
    [
        ("pi_C", "vf-chained", {"refine_next": True}, "pi_C [refine_next=True]"),
        ("pi_C", "vf-chained", {"refine_next": False}, "pi_C"),  # the default: not shown
        ("CCP eta=0.5", "cooperative-critic", {"eta": 0.5}, "CCP eta=0.5"),  # named already
        ("x", "not-installed", {"a": 1}, "x [a=1]"),
    ],
)
def test_a_row_label_carries_every_non_default_parameter(name, method, params, shown):
    config = {"configuration": name, "method": method, "params": params}
    assert _display_name(config) == shown


@pytest.mark.parametrize("task", ["pushbox", "pushbox-gates"])
def test_every_method_plans_the_same_total(task):
    loaded = registry.task(task)
    budget = Budget.from_dict({"steps": 10_000, "n_envs": 8, "n_steps": 64})
    totals = {}
    for name in ("local", "vf-chained", "single"):
        stages = plan(registry.method_class(name)(), loaded, {}, budget)
        totals[name] = sum(s.steps for s in stages)
        assert all(s.steps % (8 * 64) == 0 and s.steps > 0 for s in stages)
    chunk = 8 * 64
    assert set(totals.values()) == {-(-10_000 * loaded.n_regions // chunk) * chunk}


def _suite(**extra):
    data = {
        "name": "s",
        "tasks": ["pushbox"],
        "seeds": [0],
        "calibration_seeds": [0, 1, 2],
        "report_seeds": [100, 101],
        "tiers": {
            "smoke": {"steps": 64, "n_envs": 1, "n_steps": 64},
            "nightly": {"steps": 64, "n_envs": 1, "n_steps": 64},
        },
        "configuration": [
            {"name": "Local", "method": "local"},
            {"name": "VF", "method": "vf-chained"},
        ],
    }
    return data | extra


def test_reporting_tiers_run_the_report_seeds():
    parsed = suite.parse(_suite(contrasts=[["VF", "Local"]]))
    assert {c.seed for c in parsed.cells("nightly")} == {100, 101}
    assert {c.seed for c in parsed.cells("smoke")} == {0}
    assert parsed.contrasts == (("VF", "Local"),)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"report_seeds": [2, 100]}, r"seeds \[2\] are both calibration_seeds and report_seeds"),
        (
            {"tiers": {"nightly": {"steps": 64, "n_envs": 1, "n_steps": 64, "seeds": [1, 5]}}},
            r"tiers.nightly.seeds runs calibration seeds \[1\]",
        ),
        ({"contrasts": [["VF", "Nope"]]}, "'Nope' is not a configuration of this suite"),
        ({"contrasts": [["VF"]]}, "each entry must be"),
        ({"contrasts": "VF - Local"}, "'contrasts' must be a list"),
    ],
)
def test_bad_seed_sets_and_contrasts_are_refused(extra, message):
    with pytest.raises(SpecError, match=message):
        suite.parse(_suite(**extra))


@pytest.mark.parametrize("name", ["pushbox", "pushbox-v1", "pushbox-gates", "metaworld-push"])
def test_every_learned_task_declares_the_default_rules(name):
    task = registry.task(name)
    assert task.contrasts == contrasts.DEFAULT_RULES
    assert [contrasts.parse_rule(rule)[1:] for rule in task.contrasts] == [
        ("local", False),
        ("cooperative-critic", True),
        ("tstar", False),
        ("transition", False),
        ("single", False),
    ]


@pytest.mark.parametrize(
    ("field", "value", "problem"),
    [
        ("contrasts", [["A"]], "contrasts is not a list of [A, B] configuration names"),
        ("contrasts", "A - B", "contrasts is not a list of [A, B] configuration names"),
        ("calibration_seeds", [0, "1"], "calibration_seeds is not a list of integers"),
    ],
)
def test_a_malformed_sweep_json_is_ignored_with_the_reason(tmp_path, field, value, problem):
    import json

    from btbench.report_input import read_sweep

    (tmp_path / "sweep.json").write_text(json.dumps({"suite": "s", field: value}))
    assert read_sweep(tmp_path) == ({}, problem)
