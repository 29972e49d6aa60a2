"""Metrics as pure functions of arrays (DESIGN.md, "Metrics")."""

from __future__ import annotations

import numpy as np


def expect(weights: np.ndarray, values: np.ndarray) -> float:
    """sum_s w(s) v(s) over states with w > 0; an infinite value there makes the result infinite
    (instead of nan from 0 * inf elsewhere)."""
    v = values[weights > 0]
    infinite = v[~np.isfinite(v)]
    if infinite.size:
        return float(infinite[0])
    return float(weights[weights > 0] @ v)


def value_distance(v_config: np.ndarray, v_reference: np.ndarray) -> tuple[float, float]:
    """(max, mean) of |V_config - V_reference| over the given states."""
    diff = np.abs(v_config - v_reference)
    diff = np.where(np.isnan(diff), np.inf, diff)
    return float(diff.max()), float(diff.mean())
