"""Metrics as pure functions of arrays (docs/DESIGN.md, "Metrics")."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats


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
    values: np.ndarray, statistic=np.mean, reps: int = 9999, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """BCa bootstrap interval (`scipy.stats.bootstrap`) of `statistic` over the first axis
    (runs); `seed` fixes it for reproducible reports. One value, or values that are all equal:
    the interval is that value (nothing varies to resample). With one task this is rliable's
    stratified bootstrap; several tasks: `stratified_bootstrap_ci`."""
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return float("nan"), float("nan")
    if len(values) < 2 or np.all(values == values[0]):
        v = float(statistic(values))
        return v, v

    def interval(method: str) -> tuple[float, float]:
        result = stats.bootstrap(
            (values,),
            statistic,
            n_resamples=reps,
            confidence_level=level,
            method=method,
            rng=np.random.default_rng(seed),
            vectorized=None,
        )
        return result.confidence_interval

    low, high = interval("BCa")
    if not (np.isfinite(low) and np.isfinite(high)):  # BCa undefined (e.g. a jackknife tie)
        low, high = interval("percentile")
    scale = float(np.abs(values).max())
    return _zero_if_rounding(float(low), scale), _zero_if_rounding(float(high), scale)


def _zero_if_rounding(x: float, scale: float) -> float:
    """0 for an interval end that is 0 up to float rounding at the data's scale (a resample
    whose values cancel, e.g. 0.1 + 0.2 - 0.3, has the mean 5.6e-18, not 0)."""
    return 0.0 if abs(x) <= 1e-12 * scale else x


def stratified_bootstrap_ci(
    scores: list[np.ndarray], statistic, reps: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[Any, Any]:
    """rliable's stratified bootstrap across tasks: each task's runs are resampled with
    replacement on their own (a task never lends runs to another) and `statistic` takes the
    list of resampled per-task score arrays. Percentile interval; a statistic that returns an
    array (e.g. a performance profile over taus) gets an interval per entry."""
    rng = np.random.default_rng(seed)
    scores = [np.asarray(s, dtype=float) for s in scores]
    draws = np.array(
        [statistic([s[rng.integers(0, len(s), len(s))] for s in scores]) for _ in range(reps)]
    )
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(draws, tail, axis=0), np.percentile(draws, 100 - tail, axis=0)
    if np.ndim(low) == 0:
        return float(low), float(high)
    return low, high


def iqm(values: np.ndarray) -> float:
    """Interquartile mean (rliable's aggregate_iqm): the mean of the middle 50% of the scores,
    floor(n / 4) cut from each end (`scipy.stats.trim_mean`)."""
    return float(stats.trim_mean(np.asarray(values, dtype=float).ravel(), 0.25))


def optimality_gap(values: np.ndarray, target: float = 1.0) -> float:
    """rliable's optimality gap: mean over runs of max(target - score, 0) (scores normalised so
    that `target` is solved; success rates in [0, 1] against 1)."""
    return float(np.maximum(target - np.asarray(values, dtype=float), 0.0).mean())


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 for a run X of one method and a run Y of another: the
    Mann-Whitney U statistic of x against y over len(x) * len(y) (rliable's definition)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    return float(stats.mannwhitneyu(x, y).statistic / (len(x) * len(y)))


def performance_profile(scores: list[np.ndarray], taus: np.ndarray) -> np.ndarray:
    """rliable's score distribution: for each tau, the fraction of runs scoring above tau,
    averaged over tasks (each task weighs the same whatever its number of runs)."""
    taus = np.asarray(taus, dtype=float)
    return np.mean([(np.asarray(s)[:, None] > taus[None, :]).mean(axis=0) for s in scores], 0)


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided exact McNemar p-value of paired successes (the same episodes under two
    methods): the exact binomial test of one kind of discordant pair among all discordant
    pairs, against 1/2. No discordant pair: 1."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    if only_a + only_b == 0:
        return 1.0
    return float(stats.binomtest(only_a, only_a + only_b, 0.5).pvalue)


def binomial_ci(successes: int, trials: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval of a success probability."""
    ci = stats.binomtest(int(successes), int(trials)).proportion_ci(level, method="exact")
    return float(ci.low), float(ci.high)


def sign_flip_p(differences: np.ndarray) -> float:
    """Two-sided p-value of the paired randomisation test: under "no difference" each paired
    difference is as likely negated, so the mean's null distribution is that of all sign
    flips (exact up to 2**16 flips, `scipy.stats.permutation_test`)."""
    d = np.asarray(differences, dtype=float)
    if len(d) == 0 or np.all(d == 0):
        return 1.0
    result = stats.permutation_test(
        (d,),
        np.mean,
        permutation_type="samples",
        n_resamples=2**16,
        alternative="two-sided",
        rng=np.random.default_rng(0),
    )
    return float(min(result.pvalue, 1.0))


@dataclass(frozen=True)
class Contrast:
    """A - B on paired data: the mean difference, its interval, the probability of
    improvement, a p-value and what they say at the interval's level."""

    difference: float
    low: float
    high: float
    improvement: float  # P(A > B) over runs
    p: float
    pairs: int  # seeds paired (or episodes, at one seed)
    unit: str  # "seeds" or "episodes"

    @property
    def verdict(self) -> str:
        """ "better" or "worse" where the interval excludes 0 and the test rejects "no
        difference" at 5%, else "no detectable difference". Both: with few seeds the BCa
        interval is about the range of the differences and excludes 0 whenever they share a
        sign, while the exact sign-flip test cannot reject with 5 seeds or fewer
        (p >= 2 / 2**5)."""
        if self.p >= 0.05:
            return "no detectable difference"
        if self.low > 0:
            return "better"
        if self.high < 0:
            return "worse"
        return "no detectable difference"


def paired_contrast(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> Contrast:
    """A - B where a[s, k] and b[s, k] are the scores of paired seed s on paired evaluation
    layout k (the same episode start under both). Each seed's difference is its mean over the
    paired layouts; the interval is the BCa bootstrap over seeds of the mean difference and the
    p-value the sign-flip test over seeds; probability of improvement compares the per-seed
    means. With one seed the episodes are the unit: the bootstrap over the paired layouts, and
    for 0/1 scores McNemar's exact test (a statement about that seed only)."""
    a, b = np.atleast_2d(np.asarray(a, dtype=float)), np.atleast_2d(np.asarray(b, dtype=float))
    if a.shape != b.shape:
        raise ValueError(f"paired scores must have one shape, got {a.shape} and {b.shape}")
    if len(a) >= 2:
        d = (a - b).mean(axis=1)
        low, high = bootstrap_ci(d, level=level)
        improvement = probability_of_improvement(a.mean(axis=1), b.mean(axis=1))
        return Contrast(float(d.mean()), low, high, improvement, sign_flip_p(d), len(d), "seeds")
    d = a[0] - b[0]
    low, high = bootstrap_ci(d, level=level)
    binary = np.isin(a, (0.0, 1.0)).all() and np.isin(b, (0.0, 1.0)).all()
    p = mcnemar_exact(a[0], b[0]) if binary else sign_flip_p(d)
    improvement = probability_of_improvement(a[0], b[0])
    return Contrast(float(d.mean()), low, high, improvement, p, len(d), "episodes")


def layout_distances(values: np.ndarray, reference: np.ndarray, layouts: int) -> np.ndarray:
    """(layouts,) mean abs(V_config - V_single) over each example layout's probe states (the
    probe states come in `layouts` equal groups)."""
    return np.abs(values - reference).reshape(layouts, -1).mean(axis=1)


def layout_ci(per_layout: np.ndarray) -> tuple[float, float, float]:
    """The mean of per-layout distances with its normal 95% CI over the layouts."""
    per_layout = np.asarray(per_layout, dtype=float)
    layouts = len(per_layout)
    mean = float(per_layout.mean())
    half = 1.96 * float(per_layout.std(ddof=1)) / np.sqrt(layouts) if layouts > 1 else 0.0
    return mean, mean - half, mean + half


def hierarchical_bootstrap(
    reference: list[np.ndarray],
    candidate: list[np.ndarray],
    reps: int = 20_000,
    seed: int = 0,
) -> np.ndarray:
    """(reps,) bootstrap draws of mean(candidate) - mean(reference), each side a list of per-seed
    arrays of episode outcomes, paired by seed (the same length: seed k of both sides ran the
    same configuration and seed): seeds resampled with replacement, the same on both sides, then
    each drawn seed's episodes on each side (its mean redrawn as the mean of as many episodes
    drawn with replacement: binomially for 0/1 outcomes, else normally with the episodes'
    standard error, which is what resampling hundreds of episodes gives). With few seeds the
    episodes carry the evidence that seeds alone cannot (3 against 3 seeds cannot reach
    p < 0.05 by ranks), and the pairing keeps seed-to-seed differences out of Delta."""
    if len(reference) != len(candidate) or not reference:
        raise ValueError("hierarchical_bootstrap pairs seeds: give both sides the same seeds")
    rng = np.random.default_rng(seed)
    pick = rng.integers(len(reference), size=(reps, len(reference)))
    return _draw_means(candidate, pick, rng) - _draw_means(reference, pick, rng)


def _draw_means(groups: list[np.ndarray], pick: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    means = np.empty(pick.shape)
    for i, values in enumerate(np.asarray(g, dtype=float) for g in groups):
        n, chosen = len(values), pick == i
        count = int(chosen.sum())
        if np.isin(values, (0.0, 1.0)).all():
            draws = rng.binomial(n, values.mean(), size=count) / n
        else:
            se = values.std(ddof=1) / np.sqrt(n) if n > 1 else 0.0
            draws = values.mean() + se * rng.standard_normal(count)
        means[chosen] = draws
    return means.mean(axis=1)
