"""The report's figures, drawn from its tables (DataFrames); nothing here touches MLflow."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from mtlpose import runs

__all__ = ["plot_changes"]


def _bars(ax, ax2, df: pd.DataFrame, configs: list[str], strategies: list[str]) -> None:
    """Per strategy: the % changes with their intervals (hatched: the interval contains 0) on
    ``ax``, each cell's median with its interval on ``ax2``, in the bars' colour."""
    width = 0.8 / max(len(strategies), 1)
    x0 = np.arange(len(configs))
    for i, w in enumerate(strategies):
        sub = df[df.weighting == w].set_index(runs.TASKS).reindex(configs)
        x = x0 + (i - (len(strategies) - 1) / 2) * width
        err = np.vstack([sub.change_pct - sub.lo, sub.hi - sub.change_pct])
        bars = ax.bar(x, sub.change_pct, width, yerr=np.nan_to_num(err), capsize=2, label=w.upper())
        for bar, sig in zip(bars, sub.significant.fillna(True), strict=True):
            if not sig:
                bar.set_hatch("//")
                bar.set_alpha(0.5)
        color = bars.patches[0].get_facecolor() if len(bars.patches) else None
        merr = np.vstack([sub["median"] - sub.median_lo, sub.median_hi - sub["median"]])
        ax2.errorbar(x, sub["median"], yerr=np.nan_to_num(merr), fmt="o", ms=3, capsize=2, color=color)


def plot_changes(df: pd.DataFrame, head: str, path: Path, base: float, prior: float, order) -> None:
    """Top: % change with its interval (hatched: the interval contains 0). Bottom: each cell's median
    SPEED with its interval against the single-task baseline and the label prior."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = sorted(df.tasks.unique(), key=lambda s: (-len(s), s))
    strategies = sorted(df.weighting.unique(), key=order)
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(max(5.0, 1.5 + 0.9 * len(configs)), 6.4), sharex=True, height_ratios=(3, 2)
    )
    _bars(ax, ax2, df, configs, strategies)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_ylabel(f"% change of {head} SPEED median\n(positive = better)")
    # two lines: a grid of one or two configurations gives a narrow figure
    ax.set_title(f"{head}: change vs single-task {head}\n(95 % intervals; hatched: contains 0)")
    ax.legend(fontsize=8, ncols=min(len(strategies), 4))
    ax2.axhline(base, color="k", lw=1.0, label=f"single-task {head} {base:.3f}")
    has_prior = not math.isnan(prior)
    if has_prior:
        ax2.axhline(prior, color="tab:red", lw=1.0, ls="--", label=f"label prior {prior:.3f}")
    top = float(np.nanmax(df.median_hi.fillna(df["median"])))
    ax2.set_ylim(0, max(prior if has_prior else 0, top) * 1.1)
    ax2.set_ylabel(f"{head} SPEED median")
    ax2.legend(fontsize=8, loc="lower right")
    ax2.set_xticks(np.arange(len(configs)), [c.upper() for c in configs])
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
