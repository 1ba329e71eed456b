"""The report's figures, drawn from its tables (DataFrames); nothing here touches MLflow."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from mtlpose import runs

__all__ = ["plot_changes", "plot_front"]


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


def _ratio_label(r: float) -> str:
    return f"{r:g}" if r >= 1 else f"1/{1 / r:g}"


def plot_front(fr, path: Path) -> None:
    """P's median SPEED against H's, each with its 95 % interval: the PH front as a line through its
    cells (labelled w_H/w_P; EW's cell, ratio 1, starred), each dynamic strategy's PH cell and its
    held-fixed twin (hollow), joined by a dashed line. Lower left is better on both heads; a
    strategy's point below and left of the line beats every fixed weighting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p, h = fr.est["P"], fr.est["H"]

    def at(key):
        if key not in p.configs.index or key not in h.configs.index:
            return None
        return p.interval(key), h.interval(key)

    def draw(ax, key, **kw):
        got = at(key)
        if got is None:
            return None
        (xp, xl, xh), (yp, yl, yh) = got
        ax.errorbar([xp], [yp], xerr=[[xp - xl], [xh - xp]], yerr=[[yp - yl], [yh - yp]], capsize=2, **kw)
        return xp, yp

    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    line = [(r, at(k)) for r, k in fr.ph]
    line = [(r, got) for r, got in line if got is not None]
    if line:
        xs, ys = [g[0].estimate for _, g in line], [g[1].estimate for _, g in line]
        ax.plot(xs, ys, "-", color="0.4", lw=1.2, zorder=1, label="fixed weights (PH front)")
        for (r, _), x, y in zip(line, xs, ys, strict=True):
            ax.annotate(_ratio_label(r), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    for _, k in fr.ph:
        draw(ax, k, fmt="o", ms=4, color="0.4", elinewidth=0.6)
    draw(ax, ("ph", "ew"), fmt="*", ms=12, color="k", label="EW (w_H/w_P = 1)")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (_, strategy, twin, mine, _) in enumerate(t for t in fr.twins if t[0] == "ph"):
        c = colors[i % len(colors)]
        a = draw(ax, mine, fmt="s", ms=6, color=c, label=f"PH-{strategy.upper()}")
        held = f"PH-{strategy.upper()} mean weights held fixed"
        b = draw(ax, twin, fmt="s", ms=6, mfc="none", color=c, label=held)
        if a and b:
            ax.plot([a[0], b[0]], [a[1], b[1]], "--", color=c, lw=0.8)
    ax.set_xlabel("P median SPEED (lower is better)")
    ax.set_ylabel("H median SPEED (lower is better)")
    ax.set_title(
        "The fixed-weight front of PH (95 % intervals)\n"
        "labels: w_H / w_P; hollow: a strategy's mean weights held fixed"
    )
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
