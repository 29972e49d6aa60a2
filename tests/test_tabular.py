"""Finite MDPs: value iteration, exact policy evaluation and the Restriction (Definition 2)."""

import numpy as np
import pytest

from btbench.errors import SpecError
from btbench.tabular.mdp import FiniteMDP, evaluate_policy, greedy, outcome, value_iteration
from btbench.tabular.restriction import restrict


def chain(n: int = 4) -> FiniteMDP:
    """States 0..n-1 on a line, n-1 terminal; actions: 0 = left (stay at 0), 1 = right."""
    p = np.zeros((2, n, n))
    for s in range(n - 1):
        p[0, s, max(s - 1, 0)] = 1.0
        p[1, s, s + 1] = 1.0
    p[:, n - 1, n - 1] = 1.0
    r = np.full((2, n, n), -1.0)
    r[:, n - 1, :] = 0.0
    terminal = np.zeros(n, bool)
    terminal[-1] = True
    return FiniteMDP(P=p, R=r, gamma=1.0, terminal=terminal)


def test_value_iteration_counts_steps_to_the_goal():
    v, q = value_iteration(chain())
    assert v.tolist() == [-3.0, -2.0, -1.0, 0.0]
    assert greedy(q)[:3].tolist() == [1, 1, 1]


def test_policy_evaluation_is_exact_and_improper_policies_are_minus_infinity():
    mdp = chain()
    assert evaluate_policy(mdp, np.array([1, 1, 1, 0])).tolist() == [-3.0, -2.0, -1.0, 0.0]
    v = evaluate_policy(mdp, np.array([1, 0, 1, 0]))  # 0 <-> 1 forever; 2 reaches the goal
    assert np.isneginf(v[0]) and np.isneginf(v[1]) and v[2] == -1.0


def test_outcome_gives_success_probability_and_length():
    mdp = chain()
    result = outcome(mdp, np.array([1, 1, 1, 0]), success=mdp.terminal)
    assert result.success.tolist() == [1.0, 1.0, 1.0, 1.0]
    assert result.length.tolist() == [3.0, 2.0, 1.0, 0.0]
    stuck = outcome(mdp, np.array([0, 1, 1, 0]), success=mdp.terminal)
    assert stuck.success[0] == 0.0 and np.isinf(stuck.length[0])


def test_discounted_evaluation_matches_closed_form():
    mdp = chain()
    discounted = FiniteMDP(P=mdp.P, R=mdp.R, gamma=0.9, terminal=mdp.terminal)
    v = evaluate_policy(discounted, np.array([1, 1, 1, 0]))
    assert v[0] == pytest.approx(-(1 + 0.9 + 0.81))


def test_restriction_makes_outside_states_absorbing_with_boundary_reward():
    mdp = chain()
    region = np.array([True, True, False, False])
    v_plus = np.array([0.0, 0.0, 5.0, 0.0])
    restricted = restrict(mdp, region, v_plus)
    assert restricted.terminal.tolist() == [False, False, True, True]
    assert restricted.P[:, 2, 2].tolist() == [1.0, 1.0]
    # Crossing 1 -> 2 earns r + v_plus(2) = -1 + 5, then the episode ends.
    v, _ = value_iteration(restricted)
    assert v[:2].tolist() == [3.0, 4.0]


def test_bad_mdps_are_rejected():
    mdp = chain()
    with pytest.raises(SpecError, match="sum to 1"):
        FiniteMDP(P=mdp.P * 0.5, R=mdp.R, gamma=1.0, terminal=mdp.terminal)
    with pytest.raises(SpecError, match="must cost"):
        FiniteMDP(P=mdp.P, R=-mdp.R, gamma=1.0, terminal=mdp.terminal)
    with pytest.raises(SpecError, match="gamma"):
        FiniteMDP(P=mdp.P, R=mdp.R, gamma=1.5, terminal=mdp.terminal)
