"""The exact grid-rooms reproduction: Figures 1-2 and Lemmas 1-3 of the paper."""

import dataclasses

import numpy as np
import pytest

from btbench import registry
from btbench.errors import RegionOrderError
from btbench.metrics import expect
from btbench.tabular.mdp import evaluate_policy, trajectory
from btbench.tabular.solve import check_optimal_flow, solve
from btbench.tasks.gridrooms.grid import COL, ROOM, ROW

ALL_TASKS = [
    ("gridrooms-fig1-a", ()),
    ("gridrooms-fig1-b", ()),
    ("gridrooms-fig1-mix", ()),
    ("gridrooms-chain3", ()),
    ("gridrooms-seven", ()),
    ("gridrooms-seven", ("wall-follower",)),
]
UPPER_DOOR, LOWER_DOOR = (2, 6), (11, 6)  # (row, col) of the doors out of room 1


def method(name, **params):
    return registry.method_class(name)(params)


def cell(task, s):
    return int(task.features[s, ROW]), int(task.features[s, COL])


def exit_door(task, policy, s):
    """The first cell outside room 1 on the composed trajectory from s."""
    path = trajectory(task.mdp, policy, s, stop=task.features[:, ROOM] != 1)
    return cell(task, path[-1])


@pytest.mark.parametrize(("name", "given"), ALL_TASKS)
def test_vf_chained_reproduces_the_optimum_exactly(name, given):
    task = registry.task(name)
    solution = solve(task, method("vf-chained"), given)
    live = ~task.mdp.terminal
    # Lemma 1 / Lemma 3 (with a given controller: Lemma 2, against the constrained optimum).
    assert np.max(np.abs(solution.value - solution.optimum)[live]) <= 1e-9
    assert np.max(np.abs(solution.true_value - solution.optimum)[live]) <= 1e-9
    single = solve(task, method("single"), given)
    assert np.max(np.abs(single.true_value - solution.optimum)[live]) <= 1e-9


def test_local_leaves_by_the_lower_door_from_the_lower_half_of_room_1():
    task = registry.task("gridrooms-fig1-a")
    local = solve(task, method("local"))
    chained = solve(task, method("vf-chained"))
    index = {cell(task, s): s for s in range(task.mdp.n_states)}
    # The paper's numbers: from the lower door A is 11 steps away, from the upper door 2.
    assert local.value[index[LOWER_DOOR]] == -11.0
    assert local.value[index[UPPER_DOOR]] == -2.0
    lower_half = [s for s in np.flatnonzero(task.features[:, ROOM] == 1) if cell(task, s)[0] >= 7]
    assert lower_half
    for s in lower_half:
        assert exit_door(task, local.policy, s) == LOWER_DOOR
        if cell(task, s)[0] <= 10:  # rows 11-12 tie: both doors are equally good there
            assert exit_door(task, chained.policy, s) == UPPER_DOOR
            assert chained.true_value[s] > local.true_value[s]
    # Locally optimal: local's room-1 values are minus the steps to the nearest door.
    s = index[(9, 3)]
    assert local.value[s] == -(2 + 3) and local.true_value[s] == -(5 + 11)
    assert chained.true_value[s] == -(7 + 3 + 2)


def _room1_choice(task, policy):
    """Cells of room 1 (undrawn target) whose composed trajectory leaves by the lower door."""
    start = np.flatnonzero(task.start > 0)
    return {cell(task, s) for s in start if exit_door(task, policy, s) == LOWER_DOOR}


def test_mixed_boundary_value_maximises_the_return_under_the_30_70_mix():
    mix = registry.task("gridrooms-fig1-mix")
    chained = solve(mix, method("vf-chained"))
    assert expect(mix.start, chained.true_value) == pytest.approx(
        expect(mix.start, chained.optimum)
    )
    # Transplant the room-1 policy tailored to A alone, or to B alone, into the mixed task.
    room1 = np.flatnonzero(mix.features[:, ROOM] == 1)
    returns = {}
    lower = {}
    for target in ("a", "b"):
        tailored_task = registry.task(f"gridrooms-fig1-{target}")
        tailored = solve(tailored_task, method("vf-chained"))
        by_cell = {
            cell(tailored_task, s): tailored.policy[s] for s in range(tailored_task.mdp.n_states)
        }
        policy = chained.policy.copy()
        policy[room1] = [by_cell[cell(mix, s)] for s in room1]
        returns[target] = expect(mix.start, evaluate_policy(mix.mdp, policy))
        lower[target] = _room1_choice(mix, policy)
    best = expect(mix.start, chained.true_value)
    assert best > returns["a"] + 1e-9 and best > returns["b"] + 1e-9
    # "A slight preference for the lower door, but not as strong as if B were always the target."
    lower_mix = _room1_choice(mix, chained.policy)
    assert lower["a"] < lower_mix < lower["b"]


def test_cooperative_critic_cannot_reach_the_optimum_on_the_three_region_chain():
    task = registry.task("gridrooms-chain3")
    optimum = expect(task.start, solve(task, method("single")).optimum)
    chained = solve(task, method("vf-chained"))
    assert expect(task.start, chained.true_value) == pytest.approx(optimum, abs=1e-9)
    gaps = {}
    for eta in np.linspace(0.0, 1.0, 11):
        ccp = solve(task, method("cooperative-critic", eta=float(eta)))
        gaps[float(eta)] = optimum - expect(task.start, ccp.true_value)
    best_eta = min(gaps, key=gaps.get)
    assert all(gap > 1e-6 for gap in gaps.values()), gaps
    assert gaps[best_eta] == pytest.approx(5 / 3)  # lower-half starts take the nearer door


def test_cooperative_critic_at_eta_zero_is_optimal_on_two_regions():
    """The paper: with eta = 0 (only the next critic), CCP equals a single policy here."""
    task = registry.task("gridrooms-fig1-a")
    ccp = solve(task, method("cooperative-critic", eta=0.0))
    local = solve(task, method("local"))
    separate = solve(task, method("cooperative-critic", eta=1.0))
    live = ~task.mdp.terminal
    assert np.max(np.abs(ccp.true_value - ccp.optimum)[live]) <= 1e-9
    assert np.array_equal(separate.policy, local.policy)


def test_given_controller_is_kept_and_vf_chained_adapts_around_it():
    task = registry.task("gridrooms-seven")
    follower = task.given_controllers["wall-follower"]
    room4 = np.flatnonzero(task.region == task.region_order.index("leave room 4"))
    free = solve(task, method("vf-chained"))
    constrained = solve(task, method("vf-chained"), ("wall-follower",))
    local = solve(task, method("local"), ("wall-follower",))
    assert np.array_equal(constrained.policy[room4], follower.policy[room4])
    j = {
        name: expect(task.start, s.true_value)
        for name, s in [("free", free), ("vf", constrained), ("local", local)]
    }
    assert j["vf"] < j["free"] - 1.0  # the given controller costs something ...
    assert j["local"] < j["vf"] - 1.0  # ... and local hands over worse than vf-chained


def test_region_order_check_rejects_a_bad_ordering():
    task = registry.task("gridrooms-fig1-a")
    check_optimal_flow(task)
    reversed_order = dataclasses.replace(task, region_order=task.region_order[::-1])
    with pytest.raises(RegionOrderError, match="inconsistent"):
        check_optimal_flow(reversed_order)
    with pytest.raises(RegionOrderError):
        solve(reversed_order, method("vf-chained"))
