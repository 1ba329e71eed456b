"""The bootstrap and the paired change against cases with known answers."""

import numpy as np
import pytest

from mtlpose.sweep.report import stats


def test_median_interval_covers_the_true_median_about_95_percent_of_the_time():
    rng = np.random.default_rng(1)
    true = np.log(2.0)  # median of Exp(1), skewed like SPEED scores
    hits = 0
    for k in range(200):
        ci = stats.bootstrap_median(rng.exponential(size=240), n_boot=1000, seed=k)
        hits += ci.lo <= true <= ci.hi
    assert 0.88 <= hits / 200 <= 0.99


def test_median_interval_brackets_the_estimate_and_shrinks_with_more_images():
    rng = np.random.default_rng(2)
    small = stats.bootstrap_median(rng.exponential(size=60))
    large = stats.bootstrap_median(rng.exponential(size=2400))
    assert small.lo <= small.estimate <= small.hi
    assert (large.hi - large.lo) < 0.5 * (small.hi - small.lo)


def _paired_change(cell, base):
    """The report's change of ``cell`` against ``base`` from their paired bootstrap alone (no seed term)."""
    d = float(np.log(np.median(base)) - np.log(np.median(cell)))
    return stats.change_interval(d, stats.paired_log_ratio_var(cell, base), 1.96)


def test_identical_cells_change_by_zero_and_the_interval_contains_it():
    x = np.random.default_rng(3).exponential(size=240)
    ci = _paired_change(x, x)
    assert (ci.estimate, ci.lo, ci.hi) == (0.0, 0.0, 0.0)
    assert not ci.excludes(0)


def test_a_scaled_copy_changes_by_the_scale_in_every_replicate():
    b = np.random.default_rng(4).exponential(size=240)
    ci = _paired_change(0.8 * b, b)  # 20 % lower everywhere: 20 % better, exactly
    assert tuple(ci) == pytest.approx((20.0, 20.0, 20.0))


def test_pairing_removes_the_shared_image_difficulty():
    rng = np.random.default_rng(5)
    difficulty = rng.exponential(size=240)
    b = difficulty * (1 + 0.05 * rng.standard_normal(240))
    c = 0.9 * difficulty * (1 + 0.05 * rng.standard_normal(240))  # 10 % better on the same images
    paired = _paired_change(c, b)
    assert paired.lo < 10.0 < paired.hi and paired.excludes(0)
    # The same cells scored on independent resamples would not tell the 10 % apart from 0:
    unpaired = _paired_change(c, rng.permutation(b))
    assert unpaired.estimate == pytest.approx(paired.estimate)
    assert (paired.hi - paired.lo) < 0.5 * (unpaired.hi - unpaired.lo)


def test_unequal_or_empty_samples_are_refused():
    with pytest.raises(ValueError, match="equal length"):
        stats.paired_log_ratio_var([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="empty"):
        stats.bootstrap_median([])
