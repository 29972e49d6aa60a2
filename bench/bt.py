"""Memoryless (reactive) behavior trees evaluated on a batch of states at once.

A BT is built from Sequence / Fallback composites over Condition and Action leaves. Ticking it
on a state gives the root status and the active action (the running action leaf that decided the
tick); the set of states where action i is active is its operating region (Ögren & Sprague 2022,
Lemmas 7-8; the paper's Lemma in Section III-A). Every predicate takes a batch of states, a numpy
array whose first axis indexes states, and returns a bool array of that length.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from btbench.errors import SpecError

Predicate = Callable[[np.ndarray], np.ndarray]


class Status(IntEnum):
    RUNNING = 0
    SUCCESS = 1
    FAILURE = 2


NO_ACTION = -1


@dataclass(frozen=True, eq=False)
class Condition:
    """Leaf that returns SUCCESS where `predicate` holds and FAILURE elsewhere."""

    name: str
    predicate: Predicate


@dataclass(frozen=True, eq=False)
class Action:
    """Leaf that is RUNNING unless `success` (checked first) or `failure` holds.

    Most actions are always RUNNING and rely on a guarding condition for their postcondition.
    """

    name: str
    success: Predicate | None = None
    failure: Predicate | None = None


class _Composite:
    """Reactive (memoryless) composite: ticks its children left to right on every tick."""

    def __init__(self, *children: Node, name: str | None = None) -> None:
        if not children:
            raise SpecError(f"{type(self).__name__} needs at least one child")
        self.children: tuple[Node, ...] = children
        self.name = name or type(self).__name__


class Sequence(_Composite):
    """Ticks children while they succeed; the first other status decides."""


class Fallback(_Composite):
    """Ticks children while they fail; the first other status decides."""


Node = Condition | Action | Sequence | Fallback


@dataclass(frozen=True)
class Tick:
    """Result of ticking a BT on a batch of states."""

    status: np.ndarray  # int8 Status per state
    action: np.ndarray  # int index into BT.actions, NO_ACTION where the root is not running


@dataclass
class BT:
    """A behavior tree with its action leaves numbered in depth-first, left-to-right order."""

    root: Node
    actions: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        names = [leaf.name for leaf in _leaves(self.root) if isinstance(leaf, Action)]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise SpecError(f"BT action names must be unique, repeated: {duplicates}")
        if not names:
            raise SpecError("a BT needs at least one Action leaf")
        self.actions = tuple(names)
        self._index = {name: i for i, name in enumerate(names)}

    def action_index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise SpecError(f"unknown action {name!r}; the BT has {list(self.actions)}") from None

    def tick(self, states: np.ndarray) -> Tick:
        """Tick every state of the batch once; the tree is reactive, so order does not matter."""
        states = np.asarray(states)
        status, action = self._eval(self.root, states)
        return Tick(status=status, action=action)

    def _eval(self, node: Node, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(states)
        if isinstance(node, Condition):
            holds = _check(node.predicate, states, node.name)
            status = np.where(holds, Status.SUCCESS, Status.FAILURE).astype(np.int8)
            return status, np.full(n, NO_ACTION)
        if isinstance(node, Action):
            status = np.full(n, Status.RUNNING, dtype=np.int8)
            if node.failure is not None:
                status[_check(node.failure, states, node.name)] = Status.FAILURE
            if node.success is not None:
                status[_check(node.success, states, node.name)] = Status.SUCCESS
            running = status == Status.RUNNING
            return status, np.where(running, self._index[node.name], NO_ACTION)
        # Sequence continues past SUCCESS, Fallback past FAILURE; the first other status decides.
        passing = Status.SUCCESS if isinstance(node, Sequence) else Status.FAILURE
        status = np.full(n, passing, dtype=np.int8)
        action = np.full(n, NO_ACTION)
        pending = np.ones(n, dtype=bool)
        for child in node.children:
            child_status, child_action = self._eval(child, states)
            decided = pending & (child_status != passing)
            status[decided] = child_status[decided]
            action[decided] = child_action[decided]
            pending &= ~decided
        return status, action


def _check(predicate: Predicate, states: np.ndarray, name: str) -> np.ndarray:
    holds = np.asarray(predicate(states), dtype=bool)
    if holds.shape != (len(states),):
        raise SpecError(
            f"predicate of {name!r} returned shape {holds.shape}, expected ({len(states)},)"
        )
    return holds


def _leaves(node: Node) -> Iterator[Condition | Action]:
    if isinstance(node, Condition | Action):
        yield node
    else:
        for child in node.children:
            yield from _leaves(child)


def check_region_order(bt: BT, order: list[str] | tuple[str, ...]) -> tuple[int, ...]:
    """Validate that `order` names every action of `bt` exactly once; return BT indices in order.

    The dynamic half of the check (optimal trajectories only move to higher regions, Lemma 3)
    needs the MDP and lives with the backends (`btbench.tabular.check_optimal_flow`).
    """
    if sorted(order) != sorted(bt.actions):
        raise SpecError(
            f"region order {list(order)} must list each BT action exactly once: {list(bt.actions)}"
        )
    return tuple(bt.action_index(name) for name in order)
