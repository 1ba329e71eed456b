"""The paper's findings, each checked against the grid: the claims table of the report.

Every claim is a contrast of log median SPEEDs (:class:`mtlpose.sweep.estimates.Estimates`), e.g.
"H helps P" = the mean over the strategies and over P, PB, PS, PBS of log(P median without H / with
H). Its interval adds each configuration's variance (seeds and test images), taking configurations
as independent: they share the test images, which makes differences less variable than that, so
the interval errs wide. Effects are % changes, positive = the configuration the claim names scores
lower (better). Verdicts (:data:`RULES`): ``reproduced``, ``contradicted`` or ``inconclusive``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from mtlpose.sweep import stats
from mtlpose.sweep.estimates import Estimates

__all__ = ["CLAIMS", "EQUIVALENCE_PCT", "PAPER_TABLE3", "RULES", "claims_table", "verdict"]

# The paper's Table 3: single-task median SPEED and IQR
PAPER_TABLE3 = {"P": (0.052, 0.046), "H": (0.042, 0.035)}

EQUIVALENCE_PCT = 10.0  # "does not change": the whole interval within +-10 %

RULES = {
    "better": "reproduced if the interval is above 0, contradicted if below 0",
    "worse": "reproduced if the interval is below 0, contradicted if above 0",
    "none": f"reproduced if the interval lies within ±{EQUIVALENCE_PCT:.0f} %, contradicted if it excludes 0",
    "not_better": f"reproduced if the interval is below +{EQUIVALENCE_PCT:.0f} %, contradicted if above 0",
}


def verdict(kind: str, ci: stats.Interval | None) -> str:
    """The verdict of an effect's interval under the rule of ``kind`` (see :data:`RULES`)."""
    if ci is None or not all(math.isfinite(v) for v in ci):
        return "inconclusive"
    lo, hi, e = ci.lo, ci.hi, EQUIVALENCE_PCT
    outcome = {
        "better": (lo > 0, hi < 0),
        "worse": (hi < 0, lo > 0),
        "none": (-e < lo and hi < e, lo > 0 or hi < 0),
        "not_better": (hi < e, lo > 0),
    }[kind]
    return "reproduced" if outcome[0] else "contradicted" if outcome[1] else "inconclusive"


@dataclass(frozen=True)
class AddTask:
    """``task`` added to each of ``to`` changes the ``head``: the effect is with vs without."""

    claim: str
    head: str  # P or H
    task: str
    to: tuple[str, ...]
    kind: str


CLAIMS = (
    AddTask("H helps P", "P", "h", ("p", "pb", "ps", "pbs"), "better"),
    AddTask("B does not significantly change P", "P", "b", ("p", "ph", "ps", "phs"), "none"),
    AddTask("S hurts P", "P", "s", ("p", "ph", "pb", "phb"), "worse"),
    AddTask("S hurts H", "H", "s", ("h", "ph", "hb", "phb"), "worse"),
    AddTask("P helps H (the one task that does)", "H", "p", ("h", "hb", "hs", "hsb"), "better"),
    AddTask("B does not help H", "H", "b", ("h", "ph", "hs", "phs"), "not_better"),
)


def _contrast(terms: Sequence[tuple[Estimates, tuple, float]]) -> stats.Interval | None:
    """Σ w · y over (estimates, configuration, weight) terms, with the summed variance, as a % change
    (weights: + on the side the claim names as the baseline, - on the other)."""
    if not terms:
        return None
    d, var = 0.0, 0.0
    for est, key, w in terms:
        c = est.configs.loc[[key]].iloc[0]
        d += w * c.y
        var += w * w * (est.spread.var / c.n + c.v_img)
    q = max(est.q for est, _, _ in terms)  # the fewest degrees of freedom: the widest
    return stats.change_interval(d, var, q)


class _Grid:
    """The configurations the grid has, by task set (letters in any order) and strategy."""

    def __init__(self, est: dict[str, Estimates]) -> None:
        self.est = est
        keys = [k for e in est.values() for k in e.configs.index]
        self.names = {frozenset(t): t for t, _ in keys}
        self.strategies = sorted({w for _, w in keys if w})

    def key(self, letters, strategy: str, head: str):
        name = self.names.get(frozenset(letters))
        if name is None:
            return None
        key = (name, "" if len(name) == 1 else strategy)
        return key if head in self.est and key in self.est[head].configs.index else None

    def pairs(self, c: AddTask, strategies) -> list[tuple[tuple, tuple]]:
        out = []
        for w in strategies:
            for base in c.to:
                without, with_ = self.key(base, w, c.head), self.key(set(base) | {c.task}, w, c.head)
                if without and with_:
                    out.append((with_, without))
        return out


def _add_task_row(g: _Grid, c: AddTask, strategies=None) -> dict:
    pairs = g.pairs(c, strategies or g.strategies)
    est = g.est.get(c.head)
    terms = [(est, k, s / len(pairs)) for with_, without in pairs for k, s in ((without, 1.0), (with_, -1.0))]
    ci = _contrast(terms)
    cells = sorted({f"{a[0].upper()} vs {b[0].upper()}" for a, b in pairs})
    over = ", ".join(w.upper() for w in strategies or g.strategies)
    return _row(c.claim, f"{c.head}; {', '.join(cells)}; {len(pairs)} pairs over {over}", ci, c.kind)


def _row(claim: str, evidence: str, ci, kind: str, paper: str = "") -> dict:
    nan = float("nan")
    return {
        "claim": claim,
        "evidence": evidence,
        "effect": ci.estimate if ci else nan,
        "lo": ci.lo if ci else nan,
        "hi": ci.hi if ci else nan,
        "verdict": verdict(kind, ci),
        "rule": kind,
        "paper": paper,
    }


def _across_strategies(g: _Grid) -> dict:
    """'The trends hold across strategies': "H helps P" under each strategy alone."""
    per = {w: _add_task_row(g, CLAIMS[0], [w]) for w in g.strategies}
    per = {w: r for w, r in per.items() if math.isfinite(r["effect"])}
    claim = "The trends hold across strategies (H helps P under each)"
    if not per:
        return _row(claim, "no strategy has the pairs", None, "better")
    verdicts = {w: r["verdict"] for w, r in per.items()}
    worst = min(per, key=lambda w: per[w]["lo"])
    ci = stats.Interval(per[worst]["effect"], per[worst]["lo"], per[worst]["hi"])
    seen = set(verdicts.values())
    v = (
        "contradicted"
        if "contradicted" in seen
        else "reproduced"
        if seen == {"reproduced"}
        else "inconclusive"
    )
    each = ", ".join(f"{w.upper()} {per[w]['effect']:+.1f} % ({verdicts[w]})" for w in per)
    evidence = f"P; {each}; effect: the weakest ({worst.upper()})"
    return {**_row(claim, evidence, ci, "better"), "verdict": v}


def _strategies(g: _Grid, claim: str, named: Sequence[str], others: Sequence[str], kind: str) -> dict:
    """The mean log median of the ``others`` strategies minus the ``named`` ones' (positive: the
    named score lower), over every multi-task configuration and head that all of them trained."""
    terms, n = [], 0
    for est in g.est.values():
        for t in sorted({t for t, w in est.configs.index if w}):
            keys = {w: (t, w) for w in (*named, *others)}
            if all(k in est.configs.index for k in keys.values()):
                n += 1
                terms += [(est, keys[w], 1.0 / len(others)) for w in others]
                terms += [(est, keys[w], -1.0 / len(named)) for w in named]
    terms = [(e, k, w / n) for e, k, w in terms] if n else []
    evidence = f"{n} configuration x head pairs; {'/'.join(named).upper()} vs {'/'.join(others).upper()}"
    return _row(claim, evidence, _contrast(terms), kind)


def _ph_dwa(g: _Grid) -> dict:
    """PH + DWA is the smallest best P model: better than P, and no configuration significantly better."""
    claim = "PH with DWA is the smallest best P model"
    est = g.est.get("P")
    key, base = ("ph", "dwa"), ("p", "")
    if est is None or key not in est.configs.index or base not in est.configs.index:
        return _row(claim, "needs P and PH-DWA", None, "better", "+75 % vs P, median 0.013")
    ci = est.change(key, base)
    better = [k for k in est.configs.index if k != key and est.change(k, key).lo > 0]
    v = verdict("better", ci)
    if better:
        v = "contradicted"
    evidence = (
        f"P; PH-DWA vs P; significantly better than PH-DWA: {', '.join(_n(k) for k in better) or 'none'}"
    )
    return {**_row(claim, evidence, ci, "better", "+75 % vs P, median 0.013"), "verdict": v}


def _n(key) -> str:
    return key[0].upper() + (f"-{key[1].upper()}" if key[1] else "")


def _h_below_p(g: _Grid) -> dict:
    claim = "Single-task H scores below single-task P"
    p, h = g.est.get("P"), g.est.get("H")
    if p is None or h is None or ("p", "") not in p.configs.index or ("h", "") not in h.configs.index:
        return _row(claim, "needs P and H", None, "better", "H 0.042 vs P 0.052")
    ci = _contrast([(p, ("p", ""), 1.0), (h, ("h", ""), -1.0)])
    return _row(claim, "single-task H vs single-task P", ci, "better", "H 0.042 vs P 0.052")


def claims_table(estimates: dict[str, Estimates]) -> pd.DataFrame:
    """One row per finding of the paper: ``claim``, ``evidence`` (cells, head), ``effect`` % with its
    95 % interval ``lo``/``hi``, ``verdict``, the ``rule`` it was judged by and the ``paper``'s number."""
    g = _Grid(estimates)
    rows = [_add_task_row(g, c) for c in CLAIMS if c.head in estimates]
    rows.append(_across_strategies(g))
    rows.append(
        _strategies(
            g, "EW and DWA are the most effective strategies", ("ew", "dwa"), ("rlw", "gradnorm"), "better"
        )
    )  # noqa: E501
    rows.append(
        _strategies(
            g, "GradNorm is the least effective strategy", ("gradnorm",), ("ew", "rlw", "dwa"), "worse"
        )
    )
    rows.append(_ph_dwa(g))
    rows.append(_h_below_p(g))
    return pd.DataFrame(rows)
