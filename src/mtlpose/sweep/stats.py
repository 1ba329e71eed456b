"""Intervals of the report: bootstrap over test images (one seed), t-intervals across seeds.

With one seed, a cell's median SPEED is uncertain because the test set is a sample: the percentile
bootstrap resamples the test images. A % change against the single-task baseline is *paired*: both
networks are scored on the same resampled images in every replicate, so image difficulty (which
the two share) cancels and the interval measures the difference between the networks.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Interval", "bootstrap_median", "paired_change", "t_interval"]

N_BOOT = 2000
LEVEL = 0.95


class Interval(tuple):
    """(estimate, lo, hi)."""

    def __new__(cls, estimate: float, lo: float, hi: float):
        return super().__new__(cls, (float(estimate), float(lo), float(hi)))

    estimate = property(lambda self: self[0])
    lo = property(lambda self: self[1])
    hi = property(lambda self: self[2])

    def excludes(self, value: float = 0.0) -> bool:
        return self.lo > value or self.hi < value


def _indices(n: int, n_boot: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n, size=(n_boot, n))


def _percentiles(samples: np.ndarray, level: float) -> tuple[float, float]:
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(samples, [a, 1.0 - a])
    return float(lo), float(hi)


def bootstrap_median(x, *, n_boot: int = N_BOOT, level: float = LEVEL, seed: int = 0) -> Interval:
    """Median of ``x`` with its percentile-bootstrap interval (resampling the values)."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        raise ValueError("bootstrap of an empty sample")
    meds = np.median(x[_indices(x.size, n_boot, seed)], axis=1)
    return Interval(np.median(x), *_percentiles(meds, level))


def paired_change(cell, baseline, *, n_boot: int = N_BOOT, level: float = LEVEL, seed: int = 0) -> Interval:
    """% change of the median, ``100 (median(baseline) - median(cell)) / median(baseline)``
    (positive = the cell scores lower, i.e. better), with a paired bootstrap interval.

    Args:
        cell, baseline: per-image scores of the same test images, in the same order.
    """
    c, b = np.asarray(cell, dtype=float), np.asarray(baseline, dtype=float)
    if c.shape != b.shape or c.size == 0:
        raise ValueError(f"paired samples must be non-empty and of equal length, got {c.size} and {b.size}")
    idx = _indices(c.size, n_boot, seed)
    mb, mc = np.median(b[idx], axis=1), np.median(c[idx], axis=1)
    pct = 100.0 * (mb - mc) / mb
    est = 100.0 * (np.median(b) - np.median(c)) / np.median(b)
    return Interval(est, *_percentiles(pct, level))


def t_interval(values, level: float = LEVEL) -> Interval:
    """Mean and t-interval across seeds (it collapses to the mean for one value)."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    mean = float(np.mean(v))
    if v.size < 2:
        return Interval(mean, mean, mean)
    half = float(stats.t.ppf(0.5 + level / 2.0, v.size - 1) * np.std(v, ddof=1) / math.sqrt(v.size))
    return Interval(mean, mean - half, mean + half)
