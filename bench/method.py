"""The method plugin interface: how the controllers of a task are produced.

A method states its rules once and every backend applies them (docs/DESIGN.md, "Method"; what
each backend calls and when: docs/methods.md):
- `boundary_value`: v_plus of a forward crossing in the Restriction (Definition 2);
- `cooperative_weight`: eta of a cooperative actor objective eta * Q_own + (1 - eta) * Q_next,
  or None for a plain actor; `blend_within`: where it blends (inf: at every state);
  `next_critic`: what Q_next is at the current region's states (btbench.sb3.cooperative);
- `exit_model`: a model of each boundary that a learning backend trains from its hand-overs,
  whose bonus is added to `boundary_value` at that boundary's crossings (T-STAR's
  discriminator);
- `transition_steps` / `transition_model`: a controller of its own that acts for a few steps
  after each forward crossing into a region before that region's controller takes over, on a
  reward a method-owned model of the boundary gives and learns (transition policies' proximity
  predictor);
- `monolithic`: one controller for the whole task instead of one per region;
- `trains_backwards`: the boundary value reads the next regions' values, so a learning backend
  trains regions one at a time from the last to the first (Lemma 3) instead of all at once;
  `refines_next_values`: whether the later regions' value estimates keep learning meanwhile.
The tabular backend always solves regions from the last to the first, so `boundary_value` can
read the values of the regions after the current one.

A plugin is one class with a `name`, a `Params` dataclass whose fields are documented and
validated in `__post_init__`, and these rules. Register it in the entry-point group
`btbench.methods`.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Protocol

import numpy as np

from btbench.errors import ParameterError


@dataclasses.dataclass(frozen=True)
class NoParams:
    """This method has no parameters."""


NextValue = Callable[[], np.ndarray]
NEXT_CRITICS = ("extended", "next-replay")  # the choices of `next_critic`


class ExitModel(Protocol):
    """A model of one boundary (region i -> i + 1) of one seed, trained from its hand-overs."""

    def update(self, terminal: np.ndarray, succeeded: np.ndarray) -> None:
        """Learn from a chunk's hand-overs: the states its forward crossings reached (region i's
        terminal states) and the entry states of region i + 1's episodes that then succeeded
        (either may be empty)."""

    def bonus(self, states: np.ndarray) -> np.ndarray:
        """What a forward crossing to each of `states` earns on top of `boundary_value`."""


class TransitionModel(Protocol):
    """The model of one boundary (region i -> i + 1) of one seed that pays its transition
    controller, which acts after each forward crossing into region i + 1 until it hands over
    (`Method.transition_steps`) or its run leaves region i + 1."""

    def reward(self, obs: np.ndarray, next_obs: np.ndarray, outcome: np.ndarray) -> np.ndarray:
        """The transition controller's reward of each step obs -> next_obs. `outcome` per row:
        RUNNING, HANDED_OVER (its last step: region i + 1's controller takes over at
        next_obs), LEFT_FORWARD (the run left region i + 1 forward or the task succeeded in
        it) or LEFT_BACKWARD (it left backward or the task failed)."""

    def update(self, runs: list[tuple[np.ndarray, bool]]) -> None:
        """Learn from finished runs: each run's states (the crossing state, ..., the state it
        ended at) and whether region i + 1 then succeeded (it, or the controller it handed over
        to, left region i + 1 forward or the task succeeded there) or failed (left it backward
        or the task failed there); runs that ended in a time-out are not passed."""


RUNNING, HANDED_OVER, LEFT_FORWARD, LEFT_BACKWARD = 0, 1, 2, -1  # a transition step's outcome


def param(default: Any, doc: str) -> Any:
    """A declared method parameter: its default and a one-line description."""
    return dataclasses.field(default=default, metadata={"doc": doc})


class Method:
    name: ClassVar[str]
    Params: ClassVar[type] = NoParams
    monolithic: ClassVar[bool] = False
    trains_backwards: ClassVar[bool] = False

    def __init__(self, params: Any = None) -> None:
        self.params = params if isinstance(params, self.Params) else make_params(self, params)

    def boundary_value(self, completion_reward: float, next_value: NextValue) -> np.ndarray | float:
        """v_plus(s') of the states s' a region's forward crossings reach.

        `completion_reward` is the task's local completion reward; `next_value()` gives
        gamma * v(s') from the value estimate of the region that contains s'.
        """
        raise NotImplementedError

    def cooperative_weight(self) -> float | None:
        return None

    def refines_next_values(self) -> bool:
        """Whether a backwards-trained method keeps fitting the later regions' value estimates
        (policy evaluation only) while an earlier region learns."""
        return False

    def blend_within(self) -> float:
        """Where a cooperative objective blends: within this distance of the region's exit
        boundary (the task's `boundary_distance`); inf = at every state."""
        return math.inf

    def next_critic(self) -> str:
        """Q_next of a cooperative objective at the current region's states: "extended"
        (Bellman backups over the current region with the next region's value at forward
        crossings, as the tabular backend) or "next-replay" (the next region's own critic,
        fitted on its own replay only; a learning backend only)."""
        return "extended"

    def exit_model(self, obs_dim: int, seed: int) -> ExitModel | None:
        """A new model of one boundary for one seed (`seed`: its own random stream), or None
        (the default): no model. The learning backend trains it from the hand-overs after every
        chunk and adds its bonus at the boundary's crossings; the exact backend has no
        hand-overs to learn from and ignores it."""
        return None

    def transition_steps(self) -> int:
        """How many steps a transition controller acts after each forward crossing into a
        region (every region but the first), before handing over to that region's controller;
        0 (the default): none. Its reward comes from `transition_model`."""
        return 0

    def transition_model(self, obs_dim: int, seed: int) -> TransitionModel | None:
        """A new model of one boundary for one seed, paying and learning from its transition
        controller's runs (needed when `transition_steps` > 0; the learning backend only)."""
        return None

    def describe(self) -> str:
        return (self.__doc__ or self.name).strip().splitlines()[0]


def make_params(method: type[Method] | Method, raw: Mapping[str, Any] | None) -> Any:
    """Build a method's Params from a suite's table, naming any bad key or value."""
    cls = method.Params
    raw = dict(raw or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        accepted = sorted(fields) or "none"
        raise ParameterError(
            f"method {method.name!r} has no parameter {unknown[0]!r}; accepted: {accepted}"
        )
    hints = typing.get_type_hints(cls)
    for key, value in raw.items():
        expected = hints[key]
        if expected in (int, float) and isinstance(value, bool):
            raise ParameterError(
                f"method {method.name!r}: parameter {key!r} must be {expected.__name__}, "
                f"got {value!r}"
            )
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            if abs(value) > 2**53:
                raise ParameterError(
                    f"method {method.name!r}: parameter {key!r} = {value} is out of range"
                )
            raw[key] = float(value)
        elif expected in (int, float, str, bool) and not isinstance(value, expected):
            raise ParameterError(
                f"method {method.name!r}: parameter {key!r} must be {expected.__name__}, "
                f"got {value!r}"
            )
    try:
        return cls(**raw)
    except ParameterError:
        raise
    except (TypeError, ValueError, ArithmeticError) as exc:
        raise ParameterError(f"method {method.name!r}: {exc}") from exc


def describe_params(method: type[Method]) -> list[tuple[str, str, Any, str]]:
    """(name, type, default, doc) of each declared parameter, for `btbench list`."""
    hints = typing.get_type_hints(method.Params)
    return [
        (f.name, hints[f.name].__name__, f.default, f.metadata.get("doc", ""))
        for f in dataclasses.fields(method.Params)
    ]


def non_default(method: type[Method], params: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters in `params` that differ from the method's defaults (all of them for a
    name the method does not declare)."""
    defaults = {f.name: f.default for f in dataclasses.fields(method.Params)}
    missing = object()
    return {k: v for k, v in params.items() if defaults.get(k, missing) != v}
