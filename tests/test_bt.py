"""BT semantics on batches, the py_trees cross-check and the region-order checks."""

import numpy as np
import pytest

from btbench.bt import (
    BT,
    NO_ACTION,
    Action,
    Condition,
    Fallback,
    Sequence,
    Status,
    check_region_order,
)
from btbench.bt_pytrees import to_py_trees
from btbench.errors import SpecError


def _threshold(name: str, feature: int, cut: float) -> Condition:
    return Condition(name, lambda x: x[:, feature] > cut)


def test_sequence_of_fallbacks_gives_operating_regions():
    # Move To while far from the box, Push when near: the paper's Figure 5 tree on one feature.
    near = _threshold("near", 0, 0.5)
    done = _threshold("done", 1, 0.5)
    bt = BT(Sequence(Fallback(near, Action("move to")), Fallback(done, Action("push"))))
    states = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    tick = bt.tick(states)
    assert bt.actions == ("move to", "push")
    assert tick.action.tolist() == [0, 1, NO_ACTION, 0]
    assert tick.status.tolist() == [Status.RUNNING, Status.RUNNING, Status.SUCCESS, Status.RUNNING]


def test_action_status_predicates_and_fallback_failure():
    fails = Action("grasp", failure=lambda x: x[:, 0] > 0.5)
    bt = BT(Fallback(fails, Action("recover")))
    tick = bt.tick(np.array([[0.0], [1.0]]))
    assert tick.action.tolist() == [0, 1]
    bt2 = BT(
        Sequence(
            Action("a", success=lambda x: x[:, 0] > 0.5), Condition("no", lambda x: x[:, 0] < 0)
        )
    )
    assert bt2.tick(np.array([[1.0]])).status.tolist() == [Status.FAILURE]


def _random_node(rng: np.random.Generator, depth: int, counter: list[int], n_features: int):
    if depth == 0 or rng.random() < 0.3:
        counter[0] += 1
        k = counter[0]
        feature, cut = int(rng.integers(n_features)), float(rng.uniform(-1, 1))
        if rng.random() < 0.5:
            return _threshold(f"c{k}", feature, cut)
        success = None
        failure = None
        if rng.random() < 0.3:
            f2, c2 = int(rng.integers(n_features)), float(rng.uniform(0.5, 1))
            success = lambda x, f2=f2, c2=c2: x[:, f2] > c2  # noqa: E731
        if rng.random() < 0.3:
            f3, c3 = int(rng.integers(n_features)), float(rng.uniform(-1, -0.5))
            failure = lambda x, f3=f3, c3=c3: x[:, f3] < c3  # noqa: E731
        return Action(f"a{k}", success=success, failure=failure)
    kind = Sequence if rng.random() < 0.5 else Fallback
    children = [
        _random_node(rng, depth - 1, counter, n_features) for _ in range(rng.integers(1, 4))
    ]
    return kind(*children)


def test_batch_ticks_agree_with_py_trees_on_random_trees():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(150):
        root = _random_node(rng, depth=4, counter=[0], n_features=3)
        try:
            bt = BT(root)
        except SpecError:  # a tree of conditions only has no actions
            continue
        states = rng.uniform(-1, 1, size=(40, 3))
        tick = bt.tick(states)
        converted = to_py_trees(bt)
        for state, status, action in zip(states, tick.status, tick.action, strict=True):
            assert converted.tick(state) == (Status(status), int(action))
        checked += 1
    assert checked > 100


def test_region_order_must_name_each_action_once():
    bt = BT(Sequence(Fallback(_threshold("c", 0, 0), Action("a")), Action("b")))
    assert check_region_order(bt, ("a", "b")) == (0, 1)
    assert check_region_order(bt, ("b", "a")) == (1, 0)
    with pytest.raises(SpecError, match="exactly once"):
        check_region_order(bt, ("a", "a"))
    with pytest.raises(SpecError, match="exactly once"):
        check_region_order(bt, ("a",))


def test_bad_trees_are_rejected():
    with pytest.raises(SpecError, match="unique"):
        BT(Sequence(Action("a"), Action("a")))
    with pytest.raises(SpecError, match="shape"):
        BT(Sequence(Condition("bad", lambda x: np.ones(1, bool)), Action("a"))).tick(
            np.zeros((3, 1))
        )
