"""`cooperative-critic`: Erskine et al. 2022, Cooperative Consecutive Policies (CCP).

Each region's actor maximises eta * Q_own + (1 - eta) * Q_next, the next region's critic frozen
(the convention of the paper's related-work text: eta = 1 gives separate policies, eta = 0 only
the next critic). The own critic is trained on the region's own reward, which at a forward
crossing is the task's local completion reward, as for `local`. On a learning backend it needs
Q critics (algorithm "sac"); before a given controller (which has no Q critic) the region is
plain local. `blend_within` restricts the blend to a band before the region's exit.

What Q_next means where the next agent never acts is the crux of the method; the tabular
backend defines it as the next agent's critic extended by Bellman backups of the next agent's
own reward: Q_next(s, a) = E[r + v_plus(s')] over the current region's restriction with
v_plus(s') = gamma * V_next(s') on forward crossings, where V_next is the own-reward value of the
region that contains s' (its critic, never the task optimum). So the next critic carries what
the next agent wants, but nothing of what the agents after it want (the paper's point (d)).

The SAC backend (btbench.sb3.cooperative) defines Q_next differently: it is the next region's
own critic as that region trains it, on the next region's replay only, and the actor reads it
at every state of the current region (within `blend_within` of the exit when that is set),
states the next critic was never fitted on. There Q_next is whatever the network extrapolates,
not the backup above, so the two backends implement different CCPs (issue 23 asks for one
definition, trained where the actor reads it; not built yet).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from btbench.errors import ParameterError
from btbench.method import Method, NextValue, param


@dataclass(frozen=True)
class CooperativeParams:
    eta: float = param(0.5, "cooperative ratio: weight of the own critic, in [0, 1]")
    blend_within: float = param(
        math.inf,
        "blend only within this distance of the region's exit (task units, e.g. m); "
        "inf (default, as CCP) blends at every state",
    )

    def __post_init__(self) -> None:
        if not 0.0 <= self.eta <= 1.0:
            raise ParameterError(f"cooperative-critic: eta must be in [0, 1], got {self.eta}")
        if not self.blend_within > 0.0:
            raise ParameterError(
                f"cooperative-critic: blend_within must be > 0, got {self.blend_within}"
            )


class CooperativeCritic(Method):
    """Actor maximises eta * Q_own + (1 - eta) * Q_next with the next critic frozen (CCP)."""

    name = "cooperative-critic"
    Params = CooperativeParams

    def boundary_value(self, completion_reward: float, next_value: NextValue) -> np.ndarray | float:
        return completion_reward

    def cooperative_weight(self) -> float | None:
        return self.params.eta

    def blend_within(self) -> float:
        return self.params.blend_within
