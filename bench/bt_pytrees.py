"""Conversion of a btbench BT to a py_trees tree, for interop and as a cross-check.

The py_trees tree ticks one state at a time (about 3 µs per visited node); `BT.tick` is the
vectorised path used for training and evaluation, and the two must agree tick by tick.
"""

from __future__ import annotations

import numpy as np
import py_trees

from btbench.bt import BT, NO_ACTION, Action, Condition, Fallback, Node, Sequence, Status

_STATUS = {
    py_trees.common.Status.SUCCESS: Status.SUCCESS,
    py_trees.common.Status.FAILURE: Status.FAILURE,
    py_trees.common.Status.RUNNING: Status.RUNNING,
}


class _State:
    """The state that the leaves of one converted tree read on the current tick."""

    value: np.ndarray


class _Leaf(py_trees.behaviour.Behaviour):
    def __init__(self, leaf: Condition | Action, state: _State) -> None:
        super().__init__(name=leaf.name)
        self.leaf = leaf
        self.state = state

    def update(self) -> py_trees.common.Status:
        batch = self.state.value[None]
        if isinstance(self.leaf, Condition):
            holds = bool(self.leaf.predicate(batch)[0])
            return py_trees.common.Status.SUCCESS if holds else py_trees.common.Status.FAILURE
        if self.leaf.success is not None and bool(self.leaf.success(batch)[0]):
            return py_trees.common.Status.SUCCESS
        if self.leaf.failure is not None and bool(self.leaf.failure(batch)[0]):
            return py_trees.common.Status.FAILURE
        return py_trees.common.Status.RUNNING


class PyTreesBT:
    """A py_trees tree built from a `BT`; `tick(state)` returns (status, action index)."""

    def __init__(self, bt: BT) -> None:
        self.bt = bt
        self._state = _State()
        self.root = self._convert(bt.root)

    def _convert(self, node: Node) -> py_trees.behaviour.Behaviour:
        if isinstance(node, Condition | Action):
            return _Leaf(node, self._state)
        composite = (
            py_trees.composites.Sequence
            if isinstance(node, Sequence)
            else py_trees.composites.Selector
        )
        assert isinstance(node, Sequence | Fallback)
        children = [self._convert(child) for child in node.children]
        return composite(name=node.name, memory=False, children=children)

    def tick(self, state: np.ndarray) -> tuple[Status, int]:
        self._state.value = np.asarray(state)
        self.root.tick_once()
        status = _STATUS[self.root.status]
        tip = self.root.tip()
        # The tip can be a condition that decided the tick; only a running action is active.
        if (
            status == Status.RUNNING
            and isinstance(tip, _Leaf)
            and isinstance(tip.leaf, Action)
            and tip.status == py_trees.common.Status.RUNNING
        ):
            return status, self.bt.action_index(tip.leaf.name)
        return status, NO_ACTION


def to_py_trees(bt: BT) -> PyTreesBT:
    return PyTreesBT(bt)
