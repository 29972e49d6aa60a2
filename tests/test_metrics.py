"""The statistics of `btbench.metrics` on inputs small enough to work out by hand."""

import numpy as np
import pytest

from btbench import metrics


def test_iqm_is_the_mean_of_the_middle_half():
    # 8 scores: floor(8 / 4) = 2 cut from each end, mean of 3, 4, 5, 6.
    assert metrics.iqm(np.array([8, 1, 7, 2, 6, 3, 5, 4])) == pytest.approx(4.5)
    # An outlier moves the mean, not the IQM: [1, 2, 3, 1000] -> mean of 2, 3.
    assert metrics.iqm(np.array([1, 2, 3, 1000])) == pytest.approx(2.5)


def test_optimality_gap_counts_only_the_shortfall():
    # max(1 - 0.5, 0) = 0.5 and max(1 - 1.2, 0) = 0: mean 0.25.
    assert metrics.optimality_gap(np.array([0.5, 1.2])) == pytest.approx(0.25)
    assert metrics.optimality_gap(np.array([0.0, 0.0]), target=0.5) == pytest.approx(0.5)


def test_probability_of_improvement_counts_ties_half():
    # Pairs (x, y): (1, 1) tie 0.5, (1, 0) 1, (2, 1) 1, (2, 0) 1 -> 3.5 / 4.
    assert metrics.probability_of_improvement([1, 2], [1, 0]) == pytest.approx(0.875)
    assert metrics.probability_of_improvement([0, 0], [1, 1]) == 0.0
    assert metrics.probability_of_improvement([3, 3], [3, 3]) == pytest.approx(0.5)


def test_performance_profile_weighs_tasks_equally():
    # Task 1: 2 of 3 runs above 0.5; task 2: both runs above: (2/3 + 1) / 2 = 5/6. At tau 0.95
    # task 1 has none (0.9 is not above), task 2 both: 1/2.
    profile = metrics.performance_profile(
        [np.array([0.2, 0.6, 0.9]), np.array([1.0, 1.0])], np.array([0.5, 0.95])
    )
    np.testing.assert_allclose(profile, [5 / 6, 0.5])


def test_mcnemar_exact_uses_only_the_discordant_pairs():
    a = np.array([1, 1, 1, 1, 1, 1, 0, 0], dtype=bool)
    b = np.array([0, 0, 0, 0, 0, 1, 0, 0], dtype=bool)
    # Discordant: 5 where only a succeeds, none the other way: two-sided 2 * 0.5**5.
    assert metrics.mcnemar_exact(a, b) == pytest.approx(0.0625)
    # 2 one way and 1 the other: P(X <= 1) + P(X >= 2) for Binomial(3, 1/2) = 1.
    assert metrics.mcnemar_exact([1, 1, 0], [0, 0, 1]) == pytest.approx(1.0)
    assert metrics.mcnemar_exact([1, 0], [1, 0]) == 1.0  # no discordant pair


def test_binomial_interval_is_clopper_pearson():
    # No success in 10: the upper end solves (1 - p)**10 = 0.025.
    low, high = metrics.binomial_ci(0, 10)
    assert low == 0.0
    assert high == pytest.approx(1 - 0.025**0.1)


def test_sign_flip_test_is_exact_on_few_pairs():
    # Differences (1, 1, 1): of the 8 sign patterns only all-plus and all-minus reach |mean| 1.
    assert metrics.sign_flip_p(np.array([1.0, 1.0, 1.0])) == pytest.approx(2 / 8)
    # (2, -1): patterns' means 0.5, -1.5, 1.5, -0.5: |mean| >= 0.5 always.
    assert metrics.sign_flip_p(np.array([2.0, -1.0])) == pytest.approx(1.0)
    assert metrics.sign_flip_p(np.zeros(4)) == 1.0


def test_bootstrap_interval_of_three_seeds_is_their_range():
    # The motivating flaw: with 3 runs every resample lies within the runs' range, and the
    # BCa interval reaches both ends.
    assert metrics.bootstrap_ci(np.array([1.0, 2.0, 3.0])) == pytest.approx((1.0, 3.0))
    assert metrics.bootstrap_ci(np.array([4.0, 4.0, 4.0])) == (4.0, 4.0)
    assert metrics.bootstrap_ci(np.array([7.0])) == (7.0, 7.0)


def test_bootstrap_interval_end_that_is_zero_up_to_rounding_is_zero():
    # The resamples whose values cancel (0.1 + 0.2 - 0.7 + ...) have a mean of about 1e-17 in
    # floats: a report printed "+1.24e-17" as an interval end. It is 0.
    d = np.array([-0.7, -0.3, 0.1, -0.7, 0.0, 0.0, 0.2, 0.0])
    low, high = metrics.bootstrap_ci(d, reps=999)
    assert high == 0.0 and low == pytest.approx(-0.4625)
    # A small end that is not rounding stays.
    assert metrics.bootstrap_ci(d * 1e-20, reps=999)[0] == pytest.approx(-0.4625e-20)


def test_bootstrap_interval_covers_the_mean_and_narrows_with_more_runs():
    rng = np.random.default_rng(0)
    few, many = rng.normal(0.0, 1.0, 10), rng.normal(0.0, 1.0, 400)
    lo_few, hi_few = metrics.bootstrap_ci(few)
    lo_many, hi_many = metrics.bootstrap_ci(many)
    assert lo_few < few.mean() < hi_few and lo_many < many.mean() < hi_many
    # The normal-theory half-width 1.96 / sqrt(400) = 0.098, within 20%.
    assert (hi_many - lo_many) / 2 == pytest.approx(1.96 / 20, rel=0.2)
    assert hi_many - lo_many < hi_few - lo_few


def test_stratified_bootstrap_never_mixes_tasks():
    # Task 2 is constant, so every resample of the pooled mean is (3 * mean(task 1 resample)
    # + 10) / 5: the interval lies within [(3 * 1 + 10) / 5, (3 * 3 + 10) / 5] = [2.6, 3.8]
    # and reaches both ends (all-1 and all-3 resamples have probability 1/27 each).
    def pooled(samples):
        return np.mean(np.concatenate(samples))

    low, high = metrics.stratified_bootstrap_ci(
        [np.array([1.0, 2.0, 3.0]), np.array([5.0, 5.0])], pooled
    )
    assert (low, high) == pytest.approx((2.6, 3.8))


def test_paired_contrast_pairs_seeds_and_layouts():
    # Seed s of B is seed s of A less 0.1 on every layout: the per-seed differences are all
    # 0.1, so the interval is that point although the seeds' own spreads overlap widely.
    a = np.array([[1, 0.5, 0.9], [0.2, 0.3, 0.1], [0.7, 0.8, 0.6]])
    contrast = metrics.paired_contrast(a, a - 0.1)
    assert contrast.difference == pytest.approx(0.1)
    assert (contrast.low, contrast.high) == pytest.approx((0.1, 0.1))
    assert contrast.unit == "seeds" and contrast.pairs == 3
    # ... but 3 seeds cannot reject "no difference": the sign-flip p is 2 / 8 at best.
    assert contrast.p == pytest.approx(2 / 8)
    assert contrast.verdict == "no detectable difference"
    # Six seeds can (2 / 64 < 0.05): better one way, worse the other.
    six = np.vstack([a, a + 0.05])
    assert metrics.paired_contrast(six, six - 0.1).p == pytest.approx(2 / 64)
    assert metrics.paired_contrast(six, six - 0.1).verdict == "better"
    assert metrics.paired_contrast(six - 0.1, six).verdict == "worse"
    same = metrics.paired_contrast(a, a[[1, 2, 0]])
    assert same.difference == pytest.approx(0.0) and same.verdict == "no detectable difference"


def test_paired_contrast_of_one_seed_uses_its_episodes():
    a = np.array([[1, 1, 1, 1, 1, 0, 1, 0]])
    b = np.array([[0, 0, 0, 0, 0, 0, 1, 0]])
    contrast = metrics.paired_contrast(a, b)
    assert contrast.unit == "episodes" and contrast.pairs == 8
    assert contrast.difference == pytest.approx(5 / 8)
    assert contrast.p == pytest.approx(0.0625)  # McNemar: 5 discordant pairs, all one way
    with pytest.raises(ValueError, match="one shape"):
        metrics.paired_contrast(a, b[:, :4])
