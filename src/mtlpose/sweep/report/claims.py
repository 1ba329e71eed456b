"""The paper's findings, each checked against the grid: the claims table of the report.

Every claim is a contrast of log median SPEEDs (:class:`mtlpose.sweep.report.estimates.Estimates`), e.g.
"H helps P" = the mean over the strategies and over P, PB, PS, PBS of log(P median without H / with
H). Its interval adds each configuration's variance (seeds and test images), taking configurations
as independent: they share the test images, which makes differences less variable than that, so
the interval errs wide. Effects are % changes, positive = the configuration the claim names scores
lower (better). Verdicts (:data:`RULES`, one per claim kind, so each follows from the row's ``lo``,
``hi`` and ``rule`` alone): ``reproduced``, ``contradicted`` or ``inconclusive``. ``detectable``: the
smallest effect the contrast would declare with 80 % probability, from its own variance and quantile
(:func:`mtlpose.sweep.report.stats.detectable`): what an inconclusive verdict could have seen.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from mtlpose.sweep.report import stats
from mtlpose.sweep.report.estimates import Estimates, config_name

__all__ = [
    "CLAIMS",
    "EQUIVALENCE_PCT",
    "PAPER_TABLE3",
    "RULES",
    "Contrast",
    "claims_table",
    "detectable",
    "row",
    "verdict",
]

# The paper's Table 3: single-task median SPEED and IQR
PAPER_TABLE3 = {"P": (0.052, 0.046), "H": (0.042, 0.035)}

EQUIVALENCE_PCT = 10.0  # the margin of "does not change" / "does not help"

RULES = {
    "better": "reproduced if the interval lies above 0, contradicted if below 0",
    "worse": "reproduced if the interval lies below 0, contradicted if above 0",
    # two one-sided tests: equivalent within the margin, or different beyond it
    "none": f"reproduced if the interval lies within ±{EQUIVALENCE_PCT:.0f} %, "
    f"contradicted if it lies wholly outside ±{EQUIVALENCE_PCT:.0f} %",
    "not_better": f"reproduced if the interval lies below +{EQUIVALENCE_PCT:.0f} %, "
    f"contradicted if it lies wholly above +{EQUIVALENCE_PCT:.0f} %",
    # "at every weight": the row is the weight nearest to failing, or one that fails
    "worse_every": "reproduced if the interval lies below 0, contradicted if it lies above 0, or "
    f"holds 0 within ±{EQUIVALENCE_PCT:.0f} %",
}


def verdict(kind: str, ci: stats.Interval | None) -> str:
    """The verdict of an effect's interval under the rule of ``kind`` (see :data:`RULES`); the
    outcomes of each rule exclude each other."""
    if ci is None or not all(math.isfinite(v) for v in ci):
        return "inconclusive"
    lo, hi, e = ci.lo, ci.hi, EQUIVALENCE_PCT
    outcome = {
        "better": (lo > 0, hi < 0),
        "worse": (hi < 0, lo > 0),
        "none": (-e < lo and hi < e, lo > e or hi < -e),
        "not_better": (hi < e, lo > e),
        "worse_every": (hi < 0, lo > 0 or (hi >= 0 and -e < lo and hi < e)),
    }[kind]
    return "reproduced" if outcome[0] else "contradicted" if outcome[1] else "inconclusive"


def _pct(d: float) -> float:
    return 100.0 * (1.0 - math.exp(-d))


def _log(pct: float) -> float:
    return -math.log(1.0 - pct / 100.0)


def detectable(kind: str, var: float, df: int, level: float = stats.LEVEL) -> float:
    """The smallest effect (%, its magnitude) that a contrast of variance ``var`` on ``df`` degrees of
    freedom declares with 80 % probability under the rule of ``kind``: a directional claim's interval
    beyond 0, a margin claim's beyond the margin (on the wider, negative side for ``none``);
    ``level``: the interval's (simultaneous ones are wider)."""
    e = EQUIVALENCE_PCT
    if kind == "better":
        return _pct(stats.detectable(var, df, level=level))
    if kind in ("worse", "worse_every"):
        return -_pct(-stats.detectable(var, df, level=level))
    if kind == "not_better":
        return _pct(stats.detectable(var, df, margin=_log(e), level=level))
    return -_pct(-stats.detectable(var, df, margin=-_log(-e), level=level))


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


@dataclass(frozen=True)
class Contrast:
    """A claim's effect: its interval, the variance and degrees of freedom it came from, and the
    interval's level (below 95 % per interval where it is simultaneous over several)."""

    ci: stats.Interval
    var: float
    df: int
    level: float = stats.LEVEL


def _contrast(terms: Sequence[tuple[Estimates, tuple, float]]) -> Contrast | None:
    """Σ w · y over (estimates, configuration, weight) terms, with the summed variance, as a % change
    (weights: + on the side the claim names as the baseline, - on the other)."""
    if not terms:
        return None
    d, var = 0.0, 0.0
    for est, key, w in terms:
        c = est.configs.loc[[key]].iloc[0]
        d += w * c.y
        var += w * w * (est.spread.var / c.n + c.v_img)
    df = min(est.spread.df for est, _, _ in terms)  # the fewest degrees of freedom: the widest
    return Contrast(stats.change_interval(d, var, stats.t_quantile(0.5 + stats.LEVEL / 2, df)), var, df)


def _change(est: Estimates, key, base) -> Contrast:
    """Configuration ``key`` against ``base`` of one head, paired over the test images."""
    return Contrast(est.change(key, base), est.change_var(key, base), est.spread.df)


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


def _add_task_contrast(g: _Grid, c: AddTask, strategies) -> Contrast | None:
    pairs = g.pairs(c, strategies)
    est = g.est.get(c.head)
    return _contrast(
        [(est, k, s / len(pairs)) for with_, without in pairs for k, s in ((without, 1.0), (with_, -1.0))]
    )


def _add_task_row(g: _Grid, c: AddTask) -> dict:
    pairs = g.pairs(c, g.strategies)
    cells = sorted({f"{a[0].upper()} vs {b[0].upper()}" for a, b in pairs})
    over = ", ".join(w.upper() for w in g.strategies)
    evidence = f"{c.head}; {', '.join(cells)}; {len(pairs)} pairs over {over}"
    return row(c.claim, evidence, _add_task_contrast(g, c, g.strategies), c.kind)


def row(claim: str, evidence: str, c: Contrast | None, kind: str, paper: str = "") -> dict:
    nan = float("nan")
    return {
        "claim": claim,
        "evidence": evidence,
        "effect": c.ci.estimate if c else nan,
        "lo": c.ci.lo if c else nan,
        "hi": c.ci.hi if c else nan,
        "verdict": verdict(kind, c.ci if c else None),
        "rule": kind,
        "detectable": detectable(kind, c.var, c.df, c.level) if c else nan,
        "paper": paper,
    }


def _deciding(contrasts: dict, kind: str):
    """Of several contrasts judged as one ("each of them ..."), the one whose verdict is the whole's:
    one that contradicts if any does, else the one nearest to failing (reproduced only if all are)."""
    if kind == "better":
        worst = min(contrasts, key=lambda k: contrasts[k].ci.hi)
        return worst if contrasts[worst].ci.hi < 0 else min(contrasts, key=lambda k: contrasts[k].ci.lo)
    assert kind == "not_better"
    worst = max(contrasts, key=lambda k: contrasts[k].ci.lo)
    return (
        worst
        if contrasts[worst].ci.lo > EQUIVALENCE_PCT
        else max(contrasts, key=lambda k: contrasts[k].ci.hi)
    )


def _across_strategies(g: _Grid) -> dict:
    """'The trends hold across strategies': "H helps P" under each strategy alone; its row is the
    strategy that decides the verdict."""
    per = {w: _add_task_contrast(g, CLAIMS[0], [w]) for w in g.strategies}
    per = {w: c for w, c in per.items() if c is not None}
    claim = "The trends hold across strategies (H helps P under each)"
    if not per:
        return row(claim, "no strategy has the pairs", None, "better")
    which = _deciding(per, "better")
    each = ", ".join(
        f"{w.upper()} {c.ci.estimate:+.1f} % ({verdict('better', c.ci)})" for w, c in per.items()
    )
    return row(claim, f"P; {each}; effect: {which.upper()}, the one that decides", per[which], "better")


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
    return row(claim, evidence, _contrast(terms), kind)


PH_DWA, SINGLE_P = ("ph", "dwa"), ("p", "")
BEATS_P, LOWEST = "+75 % vs P", "PH-DWA median 0.013, the lowest"  # the paper's numbers


def _ph_dwa(g: _Grid) -> list[dict]:
    """The paper's smallest best P model, as two claims: PH + DWA beats single-task P, and no
    configuration beats PH + DWA by more than the margin (its row: the one that decides)."""
    beats, best = "PH with DWA is better than single-task P", "No P model beats PH with DWA by over 10 %"
    est, no = g.est.get("P"), "needs P and PH-DWA"
    if est is None or PH_DWA not in est.configs.index or SINGLE_P not in est.configs.index:
        return [row(beats, no, None, "better", BEATS_P), row(best, no, None, "not_better", LOWEST)]
    rows = [row(beats, "P; PH-DWA vs P", _change(est, PH_DWA, SINGLE_P), "better", BEATS_P)]
    others = {k: _change(est, k, PH_DWA) for k in est.configs.index if k != PH_DWA}
    which = _deciding(others, "not_better")
    n = sum(verdict("not_better", c.ci) == "contradicted" for c in others.values())
    evidence = (
        f"P; {len(others)} configurations vs PH-DWA, {n} beyond the margin; effect: {config_name(which)}"
    )
    rows.append(row(best, evidence, others[which], "not_better", LOWEST))
    return rows


def _h_below_p(g: _Grid) -> dict:
    claim = "Single-task H scores below single-task P"
    p, h = g.est.get("P"), g.est.get("H")
    if p is None or h is None or SINGLE_P not in p.configs.index or ("h", "") not in h.configs.index:
        return row(claim, "needs P and H", None, "better", "H 0.042 vs P 0.052")
    c = _contrast([(p, SINGLE_P, 1.0), (h, ("h", ""), -1.0)])
    return row(claim, "single-task H vs single-task P", c, "better", "H 0.042 vs P 0.052")


def claims_table(estimates: dict[str, Estimates]) -> pd.DataFrame:
    """One row per finding of the paper: ``claim``, ``evidence`` (cells, head), ``effect`` % with its
    95 % interval ``lo``/``hi``, ``verdict``, the ``rule`` it was judged by, the ``detectable`` effect
    (%) and the ``paper``'s number."""
    g = _Grid(estimates)
    rows = [_add_task_row(g, c) for c in CLAIMS if c.head in estimates]
    rows.append(_across_strategies(g))
    rows.append(
        _strategies(
            g, "EW and DWA are the most effective strategies", ("ew", "dwa"), ("rlw", "gradnorm"), "better"
        )
    )
    rows.append(
        _strategies(
            g, "GradNorm is the least effective strategy", ("gradnorm",), ("ew", "rlw", "dwa"), "worse"
        )
    )
    rows += _ph_dwa(g)
    rows.append(_h_below_p(g))
    return pd.DataFrame(rows)
