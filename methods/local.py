"""`local`: each region trained on its own reward (the paper's Move To (Local), pi_A / pi_B)."""

from __future__ import annotations

import numpy as np

from btbench.method import Method, NextValue


class Local(Method):
    """Each region maximises its own reward; completion earns the local completion reward."""

    name = "local"

    def boundary_value(self, completion_reward: float, next_value: NextValue) -> np.ndarray | float:
        return completion_reward
