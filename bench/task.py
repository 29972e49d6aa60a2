"""What a task gives the suite: a full MDP P0, its BT, and everything the metrics need."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from btbench.bt import BT, NO_ACTION, Status, check_region_order
from btbench.errors import SpecError
from btbench.tabular.mdp import FiniteMDP


@dataclass(frozen=True)
class GivenController:
    """A hand-written policy that must act in one region (Lemma 2)."""

    action: str  # the BT action (region) it replaces
    policy: np.ndarray  # (S,) action per state; only its values inside the region are used
    description: str = ""


@dataclass(frozen=True)
class GridView:
    """How the states of a grid task are drawn: a cell per state, one panel per layer."""

    walls: np.ndarray  # (H, W) bool
    cells: np.ndarray  # (S, 2) row, column of each state
    layers: np.ndarray  # (S,) panel index of each state
    layer_names: tuple[str, ...]
    labels: dict[tuple[int, int], str] = field(default_factory=dict)  # marked cells, e.g. "A"


@dataclass(frozen=True)
class TabularTask:
    """A task whose full MDP P0 is finite and solved exactly by the tabular backend.

    `features` (S, d) is what the BT's predicates see for each state; `region_order` lists the
    BT actions so that optimal trajectories move to higher indices (Lemma 3). Reaching a state
    where the root is not running ends the episode in P0 (`mdp.terminal`); the root succeeding
    there is a success.
    """

    name: str
    description: str
    mdp: FiniteMDP
    bt: BT
    features: np.ndarray
    region_order: tuple[str, ...]
    start: np.ndarray  # (S,) start distribution
    failure_reward: float  # boundary value of a backward crossing, the practical v_plus = -inf
    local_completion_reward: float = 0.0  # what `local` earns on a forward crossing
    given_controllers: dict[str, GivenController] = field(default_factory=dict)
    grid: GridView | None = None
    backend: str = "tabular"

    def __post_init__(self) -> None:
        order = check_region_order(self.bt, self.region_order)
        tick = self.bt.tick(self.features)
        running = tick.status == Status.RUNNING
        if (running == self.mdp.terminal).any():
            bad = np.flatnonzero(running == self.mdp.terminal)[:5]
            raise SpecError(
                f"{self.name}: P0's terminal states must be exactly where the BT root is not "
                f"running; states {bad.tolist()} disagree"
            )
        if not np.isclose(self.start.sum(), 1.0) or (self.start[self.mdp.terminal] > 0).any():
            raise SpecError(f"{self.name}: start distribution must sum to 1 over live states")
        for name, given in self.given_controllers.items():
            if given.action not in self.bt.actions:
                raise SpecError(f"{self.name}: given controller {name!r} names no BT action")
        object.__setattr__(self, "_tick", tick)
        object.__setattr__(self, "_order", order)

    @cached_property
    def region(self) -> np.ndarray:
        """(S,) region index per state in `region_order` numbering; -1 where the root stops."""
        to_region = np.full(len(self.bt.actions) + 1, -1)
        for position, bt_index in enumerate(self._order):
            to_region[bt_index] = position
        action = self._tick.action
        return np.where(action == NO_ACTION, -1, to_region[action])

    @cached_property
    def success(self) -> np.ndarray:
        """(S,) terminal states where the root succeeds."""
        return self._tick.status == Status.SUCCESS

    @property
    def n_regions(self) -> int:
        return len(self.region_order)

    def given(self, names: list[str] | tuple[str, ...]) -> dict[int, np.ndarray]:
        """Region index -> policy for the named given controllers."""
        out: dict[int, np.ndarray] = {}
        for name in names:
            if name not in self.given_controllers:
                raise SpecError(
                    f"task {self.name!r} has no given controller {name!r}; "
                    f"it has {sorted(self.given_controllers) or 'none'}"
                )
            controller = self.given_controllers[name]
            region = self.region_order.index(controller.action)
            if region in out:
                raise SpecError(f"two given controllers for action {controller.action!r}")
            out[region] = controller.policy
        return out
