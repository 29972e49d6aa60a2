"""`vf-chained`: the paper's method (Kartasev & Ogren, Lemmas 1-3).

Regions are solved from the last to the first; a forward crossing into s' earns
gamma * v_next(s') from the value estimate of the region that contains s' (eq. (8)). A successor
that varies, like the paper's 30% A / 70% B, needs nothing extra: the expectation over s' in the
Bellman backup weights each successor's value by its probability.

`refine_next` (off by default, the paper's procedure) keeps training the later regions' value
estimates while an earlier region learns, by policy evaluation only (their policies stay fixed,
as Lemma 3 needs). A learned critic is fitted on the states the earlier region used to hand
over; the region trained on top of it is rewarded for reaching states where that estimate is too
high, and the refinement corrects it where the new hand-overs go. Exact (tabular) values need no
refinement, so the tabular backend ignores it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from btbench.method import Method, NextValue, param


@dataclass(frozen=True)
class VFChainedParams:
    refine_next: bool = param(
        False,
        "keep fitting the later regions' value estimates (policy evaluation, their policies "
        "fixed) on the hand-overs of the region being trained; off: frozen, as the paper",
    )


class VFChained(Method):
    """Completion earns gamma * v_next(s'), the next region's value at the boundary (Lemma 1)."""

    name = "vf-chained"
    Params = VFChainedParams
    trains_backwards = True

    def refines_next_values(self) -> bool:
        return self.params.refine_next

    def boundary_value(self, completion_reward: float, next_value: NextValue) -> np.ndarray | float:
        return next_value()
