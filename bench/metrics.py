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


def bootstrap_ci(
    values: np.ndarray, statistic=np.mean, reps: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` over the first axis (runs or samples).

    With one task this is rliable's stratified bootstrap; `seed` fixes it for reproducible
    reports."""
    values = np.asarray(values, dtype=float)
    if len(values) < 2:
        v = float(statistic(values)) if len(values) else float("nan")
        return v, v
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(values), size=(reps, len(values)))
    stats = np.array([statistic(values[d]) for d in draws])
    tail = (1 - level) / 2 * 100
    return float(np.percentile(stats, tail)), float(np.percentile(stats, 100 - tail))


def iqm(values: np.ndarray) -> float:
    """Interquartile mean (rliable's aggregate_iqm for one task): mean of the middle 50%."""
    v = np.sort(np.asarray(values, dtype=float))
    cut = int(np.floor(0.25 * len(v)))
    return float(v[cut : len(v) - cut].mean())


def probe_distance(
    values: np.ndarray, reference: np.ndarray, layouts: int
) -> tuple[float, float, float]:
    """Mean abs(V_config - V_single) over probe states with a 95% CI over the example layouts
    (paper Figure 10: 100 example states x 625 agent positions each)."""
    per_layout = np.abs(values - reference).reshape(layouts, -1).mean(axis=1)
    mean = float(per_layout.mean())
    half = 1.96 * float(per_layout.std(ddof=1)) / np.sqrt(layouts) if layouts > 1 else 0.0
    return mean, mean - half, mean + half
