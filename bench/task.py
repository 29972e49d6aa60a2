"""What a task gives the suite: a full MDP P0, its BT, and everything the metrics need."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from btbench.bt import BT, NO_ACTION, Status, check_region_order
from btbench.contrasts import DEFAULT_RULES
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
        chosen = select_given(self.name, self.given_controllers, self.region_order, names)
        return {region: controller.policy for region, controller in chosen.items()}


@dataclass(frozen=True)
class EnvGivenController:
    """A hand-written policy for one region of an env task: a batch of observations in,
    a batch of actions out (Lemma 2; the paper's Push (Manual))."""

    action: str
    act: Callable[[np.ndarray], np.ndarray]
    description: str = ""


@dataclass(frozen=True)
class EnvTask:
    """A task whose full MDP P0 is a gymnasium env, solved by a learning backend.

    `make_batch(n)` gives a batched core of n episodes (arrays in, arrays out; see
    btbench.sb3.vec_env.BatchVecEnv); its step info carries what `region_rewards` need. The BT
    reads observations. `region_rewards[action](info)` is the per-step reward while that action
    runs, before completion and failure rewards (the paper's Table I); the global reward for
    "accumulated reward" is the core's own reward, which the single policy also trains on
    unless `training_reward(info)` gives it another one.
    """

    name: str
    description: str
    env_id: str
    make_batch: Callable[[int], Any]
    bt: BT
    region_order: tuple[str, ...]
    region_rewards: dict[str, Callable[[dict[str, np.ndarray]], np.ndarray]]
    probe_observations: Callable[[], np.ndarray]
    probe_layouts: int = 1  # probe states come in this many equal groups (for the CI)
    gamma: float = 0.99
    success_reward: float = 1.0
    failure_reward: float = -1.0
    local_completion_reward: float = 1.0
    # A backward crossing's reward (it ends the region's episode); None: failure_reward, the
    # practical v_plus = -inf. The paper only ends the episode (its Table I gives no reward).
    backward_reward: float | None = None
    given_controllers: dict[str, EnvGivenController] = field(default_factory=dict)
    # Published results to print beside ours: configuration-name prefix -> Table II cells.
    paper_table: dict[str, dict[str, str]] = field(default_factory=dict)
    # (region, obs) -> distance of each state to that region's exit boundary (for a
    # cooperative objective that blends only near the boundary); None if the task has none.
    boundary_distance: Callable[[int, np.ndarray], np.ndarray] | None = None
    # The single policy's per-step reward (with its success and failure terms); None: the
    # core's own reward.
    training_reward: Callable[[dict[str, np.ndarray]], np.ndarray] | None = None
    # (region, obs) -> Phi_region(obs), where a region's reward carries potential-based shaping
    # gamma * Phi(s') - Phi(s) (Phi(s') = 0 once the region's episode ends): the region's value
    # is then V - Phi (Ng et al. 1999), and a boundary value reads the next region's value of
    # the unshaped reward, gamma * (V_next(s') + Phi_next(s')). None: no shaping (zero).
    region_potential: Callable[[int, np.ndarray], np.ndarray] | None = None
    # The reward definition's revision: part of every run's identity when not 0, so a run
    # folder made under an earlier reward is stale, never resumed or pooled.
    revision: int = 0
    eval_slots: int = 500  # episodes the evaluator runs at once
    # The paper's steps in one step of this task (durations are printed in the paper's steps
    # beside its Table II): 5 where an agent decides every 5 of ML-Agents' 50 Hz steps.
    paper_steps_per_step: float = 1.0
    # The comparisons that matter on this task, as rules over methods (btbench.contrasts).
    contrasts: tuple[str, ...] = DEFAULT_RULES
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # gym.make(env_id, **env_kwargs)
    backend: str = "sb3"

    @property
    def backward_value(self) -> float:
        """The reward of a backward crossing."""
        return self.failure_reward if self.backward_reward is None else self.backward_reward

    def __post_init__(self) -> None:
        order = check_region_order(self.bt, self.region_order)
        if set(self.region_rewards) != set(self.region_order):
            raise SpecError(f"{self.name}: region_rewards must name each region exactly once")
        to_region = np.full(len(self.bt.actions) + 1, -1)
        for position, bt_index in enumerate(order):
            to_region[bt_index] = position
        object.__setattr__(self, "_to_region", to_region)

    def potential(self, region: int, obs: np.ndarray) -> np.ndarray:
        """(N,) Phi_region at `obs` (`region_potential`; zeros without one)."""
        if self.region_potential is None:
            return np.zeros(len(obs))
        return np.asarray(self.region_potential(region, obs), dtype=np.float64)

    @property
    def n_regions(self) -> int:
        return len(self.region_order)

    def region_of(self, obs: np.ndarray) -> np.ndarray:
        """(N,) region index in `region_order` numbering; -1 where the root is not running."""
        return self._to_region[self.bt.tick(obs).action]

    def given(self, names: list[str] | tuple[str, ...]) -> dict[int, EnvGivenController]:
        """Region index -> the named given controllers."""
        return select_given(self.name, self.given_controllers, self.region_order, names)


def select_given(task: str, available: dict, order: tuple[str, ...], names) -> dict[int, Any]:
    """Region index -> given controller for each name; unknown names and two controllers for
    one region are errors."""
    out: dict[int, Any] = {}
    for name in names:
        if name not in available:
            known = sorted(available) or "none"
            raise SpecError(f"task {task!r} has no given controller {name!r}; it has {known}")
        controller = available[name]
        region = order.index(controller.action)
        if region in out:
            raise SpecError(f"two given controllers for action {controller.action!r}")
        out[region] = controller
    return out
