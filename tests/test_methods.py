"""Method plugins: declared parameters, validation and registration."""

import math

import pytest

from btbench import registry
from btbench.errors import ParameterError, PluginError, SpecError
from btbench.method import describe_params
from btbench.tabular.solve import solve


def test_built_in_methods_and_tasks_are_registered_through_entry_points():
    assert {"local", "vf-chained", "cooperative-critic", "single"} <= set(registry.method_names())
    assert "gridrooms-fig1-a" in registry.task_names()


def test_unknown_plugins_name_the_known_ones():
    with pytest.raises(PluginError, match="unknown method 'nope'.*vf-chained"):
        registry.method_class("nope")
    with pytest.raises(PluginError, match="unknown task 'nope'.*gridrooms-seven"):
        registry.task("nope")


@pytest.mark.parametrize("eta", [-0.1, 1.5])
def test_eta_outside_the_unit_interval_is_rejected(eta):
    with pytest.raises(ParameterError, match=r"eta must be in \[0, 1\]"):
        registry.method_class("cooperative-critic")({"eta": eta})


def test_parameters_are_checked_by_name_and_type():
    ccp = registry.method_class("cooperative-critic")
    assert ccp({"eta": 1}).params.eta == 1.0
    with pytest.raises(ParameterError, match="no parameter 'beta'"):
        ccp({"beta": 0.5})
    with pytest.raises(ParameterError, match="must be float"):
        ccp({"eta": "high"})
    with pytest.raises(ParameterError, match="no parameter 'eta'; accepted: none"):
        registry.method_class("local")({"eta": 0.5})


def test_declared_parameters_are_listed_with_docs():
    eta, next_critic, within = describe_params(registry.method_class("cooperative-critic"))
    assert eta[:3] == ("eta", "float", 0.5)
    assert "cooperative ratio" in eta[3]
    assert next_critic[:3] == ("next_critic", "str", "extended")
    assert "Bellman backups" in next_critic[3]
    assert within[:3] == ("blend_within", "float", math.inf)
    assert "every state" in within[3]


def test_next_critic_is_one_of_its_choices_and_the_tabular_backend_takes_extended_only():
    ccp = registry.method_class("cooperative-critic")
    assert ccp({"next_critic": "next-replay"}).next_critic() == "next-replay"
    with pytest.raises(ParameterError, match="next_critic must be one of"):
        ccp({"next_critic": "mine"})
    task = registry.task("gridrooms-fig1-a")
    with pytest.raises(SpecError, match="the tabular backend's Q_next is the extended critic"):
        solve(task, ccp({"eta": 0.5, "next_critic": "next-replay"}))


def test_blend_within_must_be_positive():
    ccp = registry.method_class("cooperative-critic")
    assert ccp({"blend_within": 0.5}).blend_within() == 0.5
    assert ccp().blend_within() == math.inf
    with pytest.raises(ParameterError, match="blend_within must be > 0"):
        ccp({"blend_within": 0.0})
