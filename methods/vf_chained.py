"""`vf-chained`: the paper's method (Kartasev & Ogren, Lemmas 1-3).

Regions are solved from the last to the first; a forward crossing into s' earns
gamma * v_next(s') from the value estimate of the region that contains s' (eq. (8)). A successor
that varies, like the paper's 30% A / 70% B, needs nothing extra: the expectation over s' in the
Bellman backup weights each successor's value by its probability.
"""

from __future__ import annotations

import numpy as np

from btbench.method import Method, NextValue


class VFChained(Method):
    """Completion earns gamma * v_next(s'), the next region's value at the boundary (Lemma 1)."""

    name = "vf-chained"
    trains_backwards = True

    def boundary_value(self, completion_reward: float, next_value: NextValue) -> np.ndarray | float:
        return next_value()
