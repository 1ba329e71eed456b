"""Intervals of the report: test-image resampling and seed-to-seed training variation together.

A cell's median SPEED varies for two reasons: the test set is a sample of images (the bootstrap
resamples them), and a network trained with another seed is another network (head and neck
initialisation, data order, a strategy's own draws). Both are measured on the log of the median,
where they add: the image part by the bootstrap, the seed part by the pooled spread of the
configurations the grid trains with several seeds (:class:`SeedSpread`). A % change against a
baseline is *paired* over images (both networks scored on the same resampled images, so image
difficulty cancels) and adds the seed variance of both sides. A/A pairs, two seeds of one
configuration scored as any comparison, check the result (:mod:`mtlpose.sweep.report`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "Interval",
    "SeedSpread",
    "bootstrap_median",
    "change_interval",
    "detectable",
    "log_median_var",
    "paired_log_ratio_var",
]

N_BOOT = 2000
LEVEL = 0.95
POWER = 0.8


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


def log_median_var(x, *, n_boot: int | None = None, seed: int = 0) -> float:
    """Bootstrap variance of ``log(median(x))`` (resampling the values: the test images)."""
    x = np.asarray(x, dtype=float)
    return float(np.var(np.log(np.median(x[_indices(x.size, n_boot or N_BOOT, seed)], axis=1)), ddof=1))


def paired_log_ratio_var(cell, baseline, *, n_boot: int | None = None, seed: int = 0) -> float:
    """Bootstrap variance of ``log(median(baseline) / median(cell))``, both on the same resampled images."""
    c, b = np.asarray(cell, dtype=float), np.asarray(baseline, dtype=float)
    if c.shape != b.shape or c.size == 0:
        raise ValueError(f"paired samples must be non-empty and of equal length, got {c.size} and {b.size}")
    idx = _indices(c.size, n_boot or N_BOOT, seed)
    return float(np.var(np.log(np.median(b[idx], axis=1)) - np.log(np.median(c[idx], axis=1)), ddof=1))


class SeedSpread:
    """The seed-to-seed variance of a log median, pooled over configurations trained with several
    seeds (each contributes its within-configuration sum of squares and n - 1 degrees of freedom).

    Two seeds' medians on the same test images differ by the networks' seed-level shift and by
    where on the images each network errs; the paired bootstrap already measures the latter
    (``interaction``: half the paired variance of two seeds, per configuration), so it is taken out
    of the pooled variance and ``var`` is the seed-level part alone. The assumption, stated in the
    report and checked by its A/A pairs: that part is the same for every configuration of a head.
    With no replicated configuration ``var`` and ``df`` are 0 and the intervals hold test-image
    resampling alone (the report says so).
    """

    def __init__(self, groups, interaction=None) -> None:
        groups = [np.log(np.asarray(g, dtype=float)) for g in groups]
        interaction = list(interaction) if interaction is not None else [0.0] * len(groups)
        kept = [(g, v) for g, v in zip(groups, interaction, strict=True) if g.size > 1]
        self.df = int(sum(g.size - 1 for g, _ in kept))
        if not self.df:
            self.pooled = self.interaction = self.var = 0.0
            return
        self.pooled = float(sum(((g - g.mean()) ** 2).sum() for g, _ in kept) / self.df)
        self.interaction = float(sum((g.size - 1) * v for g, v in kept) / self.df)
        self.var = max(self.pooled - self.interaction, 0.0)

    def quantile(self, level: float = LEVEL) -> float:
        """The two-sided t quantile of ``df`` (the normal's without replicates)."""
        return t_quantile(0.5 + level / 2.0, self.df)


def change_interval(log_ratio: float, var: float, q: float) -> Interval:
    """% change ``100 (1 - exp(-d))`` of a log ratio ``d = log(baseline / cell)`` (positive = the cell
    scores lower, i.e. better) with the interval ``d +- q sqrt(var)`` mapped the same way."""
    half = q * math.sqrt(max(var, 0.0))

    def pct(d: float) -> float:
        return 100.0 * (1.0 - math.exp(-d))

    return Interval(pct(log_ratio), pct(log_ratio - half), pct(log_ratio + half))


def t_quantile(p: float, df: int) -> float:
    """The ``p`` quantile of Student's t with ``df`` degrees of freedom (the normal's for ``df`` 0)."""
    from scipy import stats

    return float(stats.t.ppf(p, df) if df else stats.norm.ppf(p))


def detectable(
    var: float, df: int, *, margin: float = 0.0, power: float = POWER, level: float = LEVEL
) -> float:
    """The smallest true log ratio whose interval ``d +- q sqrt(var)`` lies wholly beyond ``margin``
    (a log ratio) with probability ``power``: ``margin + (q + t_power) sqrt(var)``, both quantiles
    of ``df`` degrees of freedom (a normal approximation of the noncentral t)."""
    q = t_quantile(0.5 + level / 2.0, df)
    return margin + (q + t_quantile(power, df)) * math.sqrt(max(var, 0.0))
