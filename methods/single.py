"""`single`: one policy for the whole task, the monolithic baseline (the paper's pi_E)."""

from __future__ import annotations

import numpy as np

from btbench.method import Method, NextValue


class Single(Method):
    """One controller solves the full MDP P0; the BT only labels regions for the metrics."""

    name = "single"
    monolithic = True

    def boundary_value(self, completion_reward: float, next_value: NextValue) -> np.ndarray | float:
        raise TypeError("single has no region boundaries")
