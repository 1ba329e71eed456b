"""The report's page: each section as Markdown (tables by ``DataFrame.to_markdown``), then one
self-contained HTML page of it. Takes the tables; nothing here touches MLflow."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from tabulate import DataRow, TableFormat

from mtlpose import runs
from mtlpose.sweep.report import tables
from mtlpose.sweep.report.claims import RULES
from mtlpose.sweep.report.estimates import Estimates, grid_cells

__all__ = ["cells_table", "md", "write_html"]

nan = float("nan")

# Markdown's pipe table, its cells unpadded: "| a | b |", "|---|---|"
PIPES = TableFormat(
    lineabove=None,
    linebelowheader=lambda widths, aligns: "|" + "---|" * len(widths),
    linebetweenrows=None,
    linebelow=None,
    headerrow=DataRow("| ", " | ", " |"),
    datarow=DataRow("| ", " | ", " |"),
    padding=0,
    with_header_hide=None,
)


def md(df: pd.DataFrame, floatfmt: str = ".4f") -> str:
    """A table as Markdown, floats in ``floatfmt``, everything else as ``str`` gives it."""
    if df.empty:
        return "_none_\n"
    text = df.map(lambda v: format(v, floatfmt) if isinstance(v, float) else str(v))
    table = text.to_markdown(index=False, tablefmt=PIPES, stralign=None, numalign=None, disable_numparse=True)
    return table + "\n"


def blank(v: float, fmt: str) -> str:
    """``v`` in ``fmt``; "" for NaN."""
    return "" if math.isnan(v) else format(v, fmt)


def with_interval(v: float, lo: float, hi: float, fmt: str = ".3f") -> str:
    if math.isnan(v):
        return ""
    return format(v, fmt) + ("" if math.isnan(lo) or math.isnan(hi) else f" [{lo:{fmt}}, {hi:{fmt}}]")


def header(parent_id: str, cells: pd.DataFrame, profile: dict[str, str]) -> list[str]:
    parts = ["# Sweep report\n", f"Parent run `{parent_id}`; {len(cells)} cells.\n"]
    if profile:
        parts += ["## What was trained\n", "\n".join(f"- **{k}**: {v}" for k, v in profile.items()) + "\n"]
    return parts


def claims_section(claims: pd.DataFrame) -> list[str]:
    if claims.empty:
        return []
    view = claims.assign(
        effect=[with_interval(r.effect, r.lo, r.hi, "+.1f") for r in claims.itertuples()],
        verdict=[_verdict(r) for r in claims.itertuples()],
    )
    view = view.drop(columns=["lo", "hi", "detectable"])
    counts = claims.verdict.value_counts()
    rules = "; ".join(f"**{k}**: {v}" for k, v in RULES.items() if k in set(claims.rule))
    return [
        "## The paper's claims: what this grid says\n",
        f"{counts.get('reproduced', 0)} reproduced, {counts.get('contradicted', 0)} contradicted, "
        f"{counts.get('inconclusive', 0)} inconclusive (`claims.csv`). Effect: % change of the median SPEED, "
        "positive = the configuration the claim names scores lower (better), with its 95 % interval "
        "(seeds and test images, see *Intervals*). Rules: " + rules + ". Beside an inconclusive "
        "verdict: the smallest effect the grid would have declared with 80 % probability "
        "(`detectable`).\n",
        md(view),
    ]


_SIDE = {"better": "+", "worse": "-", "none": "±", "not_better": "+", "worse_every": "-"}


def _verdict(r) -> str:
    """An inconclusive verdict with what the grid could have seen: "no effect beyond ±x %"."""
    if r.verdict != "inconclusive" or not math.isfinite(r.detectable):
        return r.verdict
    return f"inconclusive (no effect beyond {_SIDE[r.rule]}{r.detectable:.0f} %)"


def floor_section(cells: pd.DataFrame) -> list[str]:
    """One line per head: do the cells beat the label prior (the image ignored)?"""
    lines = []
    ok = grid_cells(cells)
    for head in tables.pose_heads(cells):
        col, pk = runs.test_key(head), runs.prior_key(head)
        if col not in ok or pk not in ok or ok[col].notna().sum() == 0:
            continue
        g = ok[ok[col].notna()]
        ratio = g[col] / g[pk]
        lines.append(
            f"- {head}: {len(g)} cells, median SPEED {g[col].min():.3f} to {g[col].max():.3f} against the "
            f"label prior's {g[pk].mean():.3f}; the worst cell is "
            f"{ratio.max():.2f}x the prior"
            + ("" if ratio.max() < 1 else " (**not better than ignoring the image**)")
            + "."
        )
    return ["## Against the floor\n", "\n".join(lines) + "\n"] if lines else []


def caveats(failures: dict[str, tuple[int, int]]) -> list[str]:
    return [
        f"> **Caveat:** in {n} of {total} cells the {head} median SPEED is the failure value "
        f"π + 1 = {runs.failure_speed():.4f}: more than half of their test images are failures (no pose), "
        f"so {head}'s medians and its % changes there say nothing about the methods.\n"
        for head, (n, total) in failures.items()
    ]


def _spread_lines(est: dict[str, Estimates]) -> list[str]:
    lines = []
    for head, e in est.items():
        n = int((e.configs.n > 1).sum()) if not e.configs.empty else 0
        sd = float(np.sqrt(e.spread.var))
        lines.append(
            f"- {head}: seed spread σ = {sd:.3f} on the log median SPEED (a factor ×{np.exp(sd):.3f}), "
            f"from {n} configurations with several seeds ({e.spread.df} degrees of freedom; "
            f"t quantile {e.q:.2f})"
        )
    return lines


def _checks(aa: pd.DataFrame, power: pd.DataFrame) -> list[str]:
    parts = []
    if not aa.empty:
        parts += [
            f"\n**A/A check** (`aa.csv`): two seeds of one configuration, scored as any comparison with "
            f"the seed spread of the *other* configurations: {int(aa.declared.sum())} of {len(aa)} declared "
            "different (expected about 1 in 20).\n",
            md(aa.drop(columns=["spread_df"]), ".1f"),
        ]
    if not power.empty:
        seen = power[power.declared].estimate.abs()
        smallest = f"; the smallest declared: {seen.min():.0f} %" if len(seen) else ""
        parts += [
            f"\n**Power** (`power.csv`): the same network stopped early against the finished one, losses "
            f"known to be real: {int(power.declared.sum())} of {len(power)} declared{smallest}.\n",
            md(power.drop(columns=["spread_df"]), ".1f"),
        ]
    return parts


def intervals_section(est: dict[str, Estimates], checks: dict[str, pd.DataFrame], n_test: int) -> list[str]:
    """How the intervals are made, the seed spread per head, and their check: A/A pairs and power."""
    lines = _spread_lines(est)
    parts = [
        "## Intervals: seeds and test images\n",
        f"Every interval is 95 % and holds two sources: the {n_test} test images (bootstrap; paired for a "
        "change) and seed-to-seed training variation (another seed is another network). The seed spread "
        "is pooled over the configurations the grid trains with several seeds and assumed equal for every "
        "configuration of a head — the A/A check below tests that. A cell with one seed gets the whole "
        "spread; a change of two one-seed cells gets it twice.\n",
        "\n".join(lines) + "\n" if lines else "_no pose head_\n",
    ]
    if any(e.spread.df == 0 for e in est.values()):
        parts.append(
            "> **One seed per configuration:** none was trained with several seeds: the intervals hold "
            "test-image resampling alone and understate what a re-run with another seed gives.\n"
        )
    return parts + _checks(checks["aa"], checks["power"])


def table3_section(t3: pd.DataFrame) -> list[str]:
    view = t3
    if not t3.empty:
        view = pd.DataFrame(
            {
                "model": t3.model,
                "median [95 % CI]": [with_interval(r.median, r.lo, r.hi) for r in t3.itertuples()],
                "IQR": t3.iqr.map("{:.3f}".format),
                "failures": t3.failures.map(lambda v: blank(v, ".0f")),
                "label prior": t3.prior.map(lambda v: blank(v, ".3f")),
                "/ prior": (t3["median"] / t3.prior).map(lambda v: blank(v, ".2f")),
                "untrained": t3.untrained.map(lambda v: blank(v, ".3f")),
                "seeds": t3.seeds,
                "paper median": t3.paper_median.map(lambda v: blank(v, ".3f")),
                "paper IQR": t3.paper_iqr.map(lambda v: blank(v, ".3f")),
            }
        )
    return ["## Table 3: single-task SPEED score (test set)\n", md(view)]


def change_table(df: pd.DataFrame, order) -> pd.DataFrame:
    """Pivot: configurations x strategies, '+12.3 [+5.1, +19.0] *' (* = the interval excludes 0)."""
    if df.empty:
        return df

    def fmt(r):
        return with_interval(r.change_pct, r.lo, r.hi, "+.1f") + (" *" if r.significant else "")

    out = df.assign(cell=df.apply(fmt, axis=1)).pivot(index="tasks", columns="weighting", values="cell")
    out = out.reindex(sorted(out.index, key=lambda s: (-len(s), s)))
    out = out[sorted(out.columns, key=order)]
    out.index = [i.upper() for i in out.index]
    return out.reset_index(names="config").fillna("")


def figure_section(fig_no: int, head: str, df: pd.DataFrame, order, png: str | None) -> list[str]:
    parts = [
        f"\n## Fig. {fig_no}: % change of the {head} SPEED median vs single-task {head} "
        "(positive = better)\n",
        "95 % intervals: seeds and the paired test images (see *Intervals*); `*`: the interval excludes 0.\n",
        md(change_table(df, order), ".1f"),
    ]
    return parts + ([f"\n![Fig. {fig_no}]({png})\n"] if png else [])


def front_section(table: pd.DataFrame, png: str | None) -> list[str]:
    """The fixed-weight front: its cells beside EW's, the held-fixed twins, its figure."""
    view = table[["part", "config", "weights", "copies"]].copy()
    for h in ("P", "H"):
        if f"{h}_median" in table:
            cols = zip(table[f"{h}_median"], table[f"{h}_lo"], table[f"{h}_hi"], strict=True)
            view[f"{h} median [95 % CI]"] = [with_interval(m, lo, hi) for m, lo, hi in cols]
    parts = [
        "\n## The fixed-weight front: does a strategy buy anything beyond its weights?\n",
        "Cells trained with fixed weights (`weighting=static`, `front.csv`): PH with w_H/w_P from 1/16 "
        "to 16, PS with w_S/w_P up to 1 (ratio 1 is EW's cell of the grid), and each dynamic strategy's "
        "cell trained again with its own mean weights held fixed (`copies`). A strategy whose point lies "
        "below and left of the front's line beats every fixed weighting on both heads; one equal to its "
        "twin gains nothing from moving its weights. One seed per cell: the intervals include the grid's "
        "seed spread, and a claim that picks the front's best cell pays for the pick (see *claims*).\n",
        md(view),
    ]
    return parts + ([f"\n![The fixed-weight front]({png})\n"] if png else [])


def strategies_section(cells: pd.DataFrame, order) -> list[str]:
    """How often each strategy acted: the share of its training steps whose weights were not uniform."""
    col = runs.ACTING_SHARE
    if cells.empty or col not in cells:
        return []
    multi = grid_cells(cells)
    multi = multi[~multi.single_task & multi[col].notna()]
    if multi.empty:
        return []
    g = multi.groupby("weighting")[col]
    df = pd.DataFrame({"cells": g.size(), "min": g.min(), "median": g.median(), "max": g.max()})
    df = df.reindex(sorted(df.index, key=order)).reset_index(names="strategy")
    for c in ("min", "median", "max"):
        df[c] = df[c].map("{:.0%}".format)
    return [
        "\n## What each strategy did\n",
        "Share of a cell's training steps at which the strategy's task weights differ from uniform (EW) "
        f"by more than 1 % (`{col}`; every step's weights are logged as "
        f"`{runs.weight_key('<code>', epoch=False)}`).\n",
        md(df),
    ]


def _pose_cells(cells: pd.DataFrame, i, heads: list[str], est: dict[str, Estimates]) -> dict[str, str]:
    """A cell's median [CI], / label prior and failures of every pose head."""
    row = {}
    for head in heads:
        v, lo, hi = tables.run_interval(cells, i, head, est.get(head))
        prior = float(tables.column(cells, runs.prior_key(head)).at[i])
        fail = float(tables.column(cells, runs.test_key(head, "failures")).at[i])
        row[head] = with_interval(v, lo, hi)
        row[f"{head} / prior"] = "" if math.isnan(v) or math.isnan(prior) else f"{v / prior:.2f}"
        row[f"{head} failures"] = blank(fail, ".0f")
    return row


def _task_cells(cells: pd.DataFrame, i, meta: dict[str, dict], domains: list[str]) -> dict[str, str]:
    """A cell's headline metric of every task that produces no pose, on each test set."""
    row = {}
    for code, m in meta.items():
        if m.get("pose"):
            continue
        for name in runs.outputs([code], domains):
            key = runs.test_key(name, m["headline"])
            if key in cells:
                row[f"{name} {m['headline']}"] = blank(cells.at[i, key], ".3f")
    return row


def _weight_cells(cells: pd.DataFrame, i, single: bool) -> dict[str, str]:
    """The last epoch's mean weight of each of the cell's tasks, and the share of steps it acted."""
    codes = runs.read_task_meta(cells.at[i, runs.TASK_META])
    weights = {c: float(tables.column(cells, runs.weight_key(c)).at[i]) for c in codes}
    shown = [f"{c} {w:.2f}" for c, w in weights.items() if not math.isnan(w)]
    acting = float(tables.column(cells, runs.ACTING_SHARE).at[i])
    return {
        "weights (last epoch)": " ".join(shown) if len(shown) > 1 else "",
        "acting": "" if math.isnan(acting) or single else f"{acting:.0%}",
    }


def cells_table(cells: pd.DataFrame, est: dict[str, Estimates]) -> pd.DataFrame:
    """Every cell: status, each pose head's median [CI] (a one-seed interval: seeds and test images),
    / label prior and failures, the other tasks' headline metrics, the last epoch's mean weights and
    the share of steps at which the strategy acted."""
    meta, heads, domains = tables.tasks_of(cells), tables.pose_heads(cells), tables.domains_of(cells)
    rows = []
    for r in cells.itertuples():
        # a single-task cell is the same under every strategy: it trained under whichever came first
        check = f" (stopped at {r.stop_after})" if str(r.stop_after or "") else ""
        row = {
            "tasks": r.tasks + check,
            "weighting": "(any)" if r.single_task else r.weighting,
            "seed": r.seed,
            "status": r.status,
        }
        row |= _pose_cells(cells, r.Index, heads, est) | _task_cells(cells, r.Index, meta, domains)
        rows.append(row | _weight_cells(cells, r.Index, r.single_task))
    return pd.DataFrame(rows)


def qualitative_section(png: Path) -> list[str]:
    cell = png.stem.removeprefix("qualitative_").replace("_", "-", 1).upper()
    return [f"\n## Qualitative: {cell} on a test image\n", f"![{cell}]({png.name})\n"]


def status_section(cells: pd.DataFrame) -> list[str]:
    if cells.empty:
        return []
    bad = cells[cells.status != "FINISHED"][["tasks", "weighting", "seed", "status", "error"]]
    timing = cells[["tasks", "weighting", "seed", "status", "wall_s", "reused_from"]].copy()
    return [
        "\n## Failed or unfinished cells\n",
        md(bad),
        "\n## Timing (wall seconds per cell; reused cells cost 0)\n",
        md(timing, ".1f"),
        f"\nTotal training wall time: {cells.wall_s.sum():.1f} s over "
        f"{int((cells.reused_from == '').sum())} trained cells.\n",
    ]


_CSS = """
body { font: 14px/1.45 system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; }
table { border-collapse: collapse; font-size: 12.5px; margin: 0.5em 0 1.2em; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: right; white-space: nowrap; }
th:first-child, td:first-child { text-align: left; }
blockquote { background: #fff4e0; border-left: 4px solid #e0a040; margin: 0.5em 0; padding: 0.3em 1em; }
img { max-width: 100%; }
"""


def write_html(md_path: Path, html_path: Path) -> Path:
    """``report.md`` as one self-contained page: tables as HTML, figures inlined (data URIs), so the
    MLflow artifact viewer shows the whole report."""
    import base64

    import markdown

    body = markdown.markdown(md_path.read_text(), extensions=["tables"])
    for png in sorted(md_path.parent.glob("*.png")):
        uri = "data:image/png;base64," + base64.b64encode(png.read_bytes()).decode()
        body = body.replace(f'src="{png.name}"', f'src="{uri}"')
    html_path.write_text(
        f'<!doctype html><html><head><meta charset="utf-8"><title>Sweep report</title>'
        f"<style>{_CSS}</style></head><body>{body}</body></html>"
    )
    return html_path
