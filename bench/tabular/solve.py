"""The tabular backend: apply a method's rules to every region of a finite task, exactly.

Regions are solved from the last to the first (Lemma 3). Region i is the Restriction of P0 to
its states (Definition 2) with v_plus = the method's boundary value on forward crossings, the
task's failure reward on backward ones and 0 at P0's terminal states (their value). A given
controller is evaluated on its restriction instead of optimised (Lemma 2, Remark 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from btbench.errors import RegionOrderError, SpecError
from btbench.method import Method
from btbench.tabular.mdp import (
    TIE_TOLERANCE,
    FiniteMDP,
    Outcome,
    evaluate_policy,
    greedy,
    outcome,
    value_iteration,
)
from btbench.tabular.restriction import restrict
from btbench.task import TabularTask


@dataclass(frozen=True)
class Solution:
    policy: np.ndarray  # (S,) the BT-composed policy: each state's region controller's action
    value: np.ndarray  # (S,) V_config: value estimate of the region that contains the state
    optimum: np.ndarray  # (S,) V* of P0, constrained by the given controllers (Lemma 2)
    true_value: np.ndarray  # (S,) exact value of the composed policy on P0
    outcome: Outcome  # exact success probability and episode length on P0
    region_policies: dict[int, np.ndarray]  # region -> policy of its controller


def allowed_actions(task: TabularTask, given: dict[int, np.ndarray]) -> np.ndarray:
    """(S, A) mask of the constrained MDP of Lemma 2: one action where a given controller acts."""
    allowed = np.ones((task.mdp.n_states, task.mdp.n_actions), dtype=bool)
    for region, policy in given.items():
        states = np.flatnonzero(task.region == region)
        allowed[states] = False
        allowed[states, policy[states]] = True
    return allowed


def optimum(task: TabularTask, given: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """V* and Q* of P0, or of the constrained P0 when controllers are given."""
    return value_iteration(task.mdp, allowed_actions(task, given))


def check_optimal_flow(
    task: TabularTask,
    given: dict[int, np.ndarray] | None = None,
    optimal_values: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    """Lemma 3's condition: an optimal policy exists whose transitions never go to a lower region.

    That holds when every live state has an optimal action all of whose successors lie in the
    same or a higher region (or are terminal); ties with backward moves are allowed. Raises
    RegionOrderError naming the first state where every optimal action can go backwards.
    `optimal_values` (V*, Q*) of the constrained P0 are computed here when not given.
    """
    given = given or {}
    allowed = allowed_actions(task, given)
    v_star, q_star = optimal_values or optimum(task, given)
    optimal = (q_star >= v_star - TIE_TOLERANCE) & allowed.T  # (A, S)
    successor_region = np.where(task.region >= 0, task.region, np.iinfo(np.int64).max)
    backward = (task.mdp.P > 0) & (successor_region[None, None, :] < task.region[None, :, None])
    forward_optimal = (optimal & ~backward.any(axis=2)).any(axis=0)
    bad = np.flatnonzero(~forward_optimal & ~task.mdp.terminal)
    if bad.size:
        s = int(bad[0])
        a = int(np.flatnonzero(optimal[:, s])[0])
        s_next = int(np.flatnonzero(backward[a, s])[0])
        order = task.region_order
        raise RegionOrderError(
            f"{task.name}: region order {list(order)} is inconsistent: every optimal action in "
            f"state {s} ({order[task.region[s]]}) can lead to a lower region, e.g. to state "
            f"{s_next} ({order[task.region[s_next]]})"
        )


def boundary_values(
    task: TabularTask, region: int, forward_value: np.ndarray | float
) -> np.ndarray:
    """v_plus over all states for the restriction of `region` (eqs. (7)-(8))."""
    v_plus = np.zeros(task.mdp.n_states)
    forward = task.region > region
    v_plus[forward] = np.broadcast_to(forward_value, v_plus.shape)[forward]
    v_plus[(task.region >= 0) & (task.region < region)] = task.failure_reward
    return v_plus


def solve(task: TabularTask, method: Method, given_names: tuple[str, ...] = ()) -> Solution:
    given = task.given(given_names)
    mdp = task.mdp
    v_star, q_star = optimum(task, given)
    check_optimal_flow(task, given, (v_star, q_star))
    if method.monolithic:
        policy = greedy(q_star)
        value = v_star.copy()
        region_policies = {i: policy for i in range(task.n_regions)}
    else:
        policy, value, region_policies = _solve_regions(task, method, given)
    return Solution(
        policy=policy,
        value=value,
        optimum=v_star,
        true_value=evaluate_policy(mdp, policy),
        outcome=outcome(mdp, policy, task.success),
        region_policies=region_policies,
    )


def _solve_regions(
    task: TabularTask, method: Method, given: dict[int, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
    mdp = task.mdp
    gamma = mdp.gamma
    policy = np.zeros(mdp.n_states, dtype=np.int64)
    value = np.zeros(mdp.n_states)
    region_policies: dict[int, np.ndarray] = {}
    eta = method.cooperative_weight()
    if eta is not None and np.isfinite(method.blend_within()):
        raise SpecError(f"{method.name}: the tabular backend blends at every state (blend_within)")
    if eta is not None and method.next_critic() != "extended":
        raise SpecError(
            f"{method.name}: the tabular backend's Q_next is the extended critic "
            f"(next_critic 'extended'), not {method.next_critic()!r}"
        )
    for i in reversed(range(task.n_regions)):
        states = task.region == i
        own_boundary = method.boundary_value(task.local_completion_reward, lambda: gamma * value)
        own = restrict(mdp, states, boundary_values(task, i, own_boundary))
        if i in given:
            region_policy = given[i]
        elif eta is None:
            region_policy = greedy(value_iteration(own)[1])
        else:
            region_policy = _cooperative_policy(mdp, own, task, i, eta, gamma * value)
        value[states] = evaluate_policy(own, region_policy)[states]
        policy[states] = region_policy[states]
        region_policies[i] = region_policy
    return policy, value, region_policies


def _cooperative_policy(
    mdp: FiniteMDP,
    own: FiniteMDP,
    task: TabularTask,
    region: int,
    eta: float,
    next_value: np.ndarray,
) -> np.ndarray:
    """Greedy in eta * Q_own + (1 - eta) * Q_next (methods/cooperative_critic.py defines both).

    Q_own is the converged own-reward critic of the restriction; Q_next extends the next
    regions' own-reward critics over this region by Bellman backups.
    """
    _, q_own = value_iteration(own)
    states = task.region == region
    _, q_next = value_iteration(restrict(mdp, states, boundary_values(task, region, next_value)))
    return greedy(eta * q_own + (1.0 - eta) * q_next)
