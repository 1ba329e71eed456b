"""The fixed-weight front of a grid (``sweeps/front.yaml``): does a strategy buy anything beyond its
weights? (Xin et al. 2022 and Kurin et al. 2022 compare methods with the front of fixed weightings;
the held-fixed twin, a method's own mean weights held fixed, is Gama & Grassi's control.)

Front cells are the experiment's FINISHED fixed-weight runs (``weighting=static``) trained on the
grid's data, whichever launch trained them. Each is a configuration of its own here (its weights
in its name), scored with the grid's seed spread (it has one seed), beside the grid's cells: the
ratio-1 cells of the PH front and of the scale of S are the grid's PH-EW and PS-EW (EW's network).

Claims (rows of ``claims.csv``, each named with "fixed weight"):

* "<S> beats every fixed weighting of PH", per pose head: the strategy's PH cell against the front's
  best cell for that head. Picking the best of K cells picks the one whose noise flatters it most;
  the interval is therefore simultaneous over the K cells (Bonferroni: the t quantile of
  1 - 0.05 / 2K), so that it holds for whichever cell is picked, and the evidence states K and the
  quantile. The rule: ``better``.
* "<S> gains nothing over its own weights held fixed": the strategy's cells (PH, PHBS) against their
  twins, the mean of the log ratios over the configurations and heads; an equivalence claim
  (``none``, within the margin).
* "S hurts P at every fixed weight": every PS cell against single-task P, simultaneous over the K
  weights; the row is the weight that decides (``worse_every``): reproduced if the interval of
  the cell nearest to helping still lies below 0, contradicted if some weight helps P or is
  equivalent to P alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pandas as pd

from mtlpose import runs
from mtlpose.sweep.report import stats
from mtlpose.sweep.report.claims import Contrast, row, verdict
from mtlpose.sweep.report.estimates import Estimates, grid_cells

__all__ = ["Front", "front_claims", "front_table", "of"]

DYNAMIC = ("rlw", "dwa", "gradnorm")  # the quick grid's strategies whose weights move during training
HEADS = ("P", "H")


def _label(row) -> str:
    """A front cell's strategy in the report: ``static P=1,H=0.25``, or ``rlw held fixed``."""
    if row[runs.HELD_OF]:
        return f"{row[runs.HELD_OF]} held fixed"
    return f"static {row[runs.FIXED_WEIGHTS]}"


def _ratio(weights: str, code: str) -> float:
    w = runs.read_weights(weights)
    return w.get(code, 1.0) / w.get("P", 1.0)


@dataclass
class Front:
    """The estimates of the grid and front cells together, and which configuration is which."""

    est: dict[str, Estimates]  # pose head -> estimates over the grid and the front cells
    ph: list[tuple[float, tuple]]  # (w_H / w_P, configuration) of the PH front, ratio 1 = PH-EW
    ps: list[tuple[float, tuple]]  # (w_S / w_P, configuration) of the scale of S, ratio 1 = PS-EW
    twins: list[tuple[str, str, tuple, tuple, str]]  # (tasks, strategy, the twin's, the strategy's, weights)

    @property
    def empty(self) -> bool:
        return not (self.ph or self.ps or self.twins)


def of(cells: pd.DataFrame, front: pd.DataFrame, images: dict[str, pd.DataFrame], heads) -> Front:
    """The front of a grid (``cells``: its runs) from the front cells (``front``: the experiment's)."""
    grid = grid_cells(cells)
    done = front[front.status == "FINISHED"] if not front.empty else front
    if done.empty or grid.empty:
        return Front({}, [], [], [])
    done = done.assign(**{runs.WEIGHTING: done.apply(_label, axis=1), runs.SINGLE_TASK: False})
    # configurations of their own here (their weights in their label), not the grid's left-outs
    both = pd.concat([grid, done.assign(**{runs.FIXED_WEIGHTS: ""})], ignore_index=True)
    est = {h: Estimates.of(both, images, h) for h in heads if h in HEADS}
    keys = set().union(*(set(e.configs.index) for e in est.values())) if est else set()

    def points(tasks: str, code: str) -> list[tuple[float, tuple]]:
        rows = done[(done[runs.TASKS] == tasks) & (done[runs.HELD_OF] == "")]
        out = {_ratio(r[runs.FIXED_WEIGHTS], code): (tasks, r[runs.WEIGHTING]) for _, r in rows.iterrows()}
        if out and (tasks, "ew") in keys:
            out.setdefault(1.0, (tasks, "ew"))
        return sorted((r, k) for r, k in out.items() if k in keys)

    twins = []
    for _, r in done[done[runs.HELD_OF] != ""].drop_duplicates([runs.TASKS, runs.HELD_OF]).iterrows():
        mine, theirs = (r[runs.TASKS], r[runs.WEIGHTING]), (r[runs.TASKS], r[runs.HELD_OF])
        if mine in keys and theirs in keys:
            twins.append((r[runs.TASKS], r[runs.HELD_OF], mine, theirs, r[runs.FIXED_WEIGHTS]))
    return Front(est, points("ph", "H"), points("ps", "S"), sorted(twins))


def _head_cols(fr: Front, key) -> dict:
    out = {}
    for head, e in fr.est.items():
        ci = e.interval(key) if key in e.configs.index else stats.Interval(math.nan, math.nan, math.nan)
        out.update({f"{head}_median": ci.estimate, f"{head}_lo": ci.lo, f"{head}_hi": ci.hi})
    return out


def front_table(fr: Front) -> pd.DataFrame:
    """``front.csv``: one row per fixed-weight cell (the ratio-1 cells: EW's, from the grid) and per
    held-fixed twin, with each pose head's median SPEED and its 95 % interval."""
    rows = []
    for part, pts, code in (("PH front", fr.ph, "H"), ("scale of S", fr.ps, "S")):
        for ratio, key in pts:
            weights = "EW (all 1)" if key[1] == "ew" else key[1].removeprefix("static ")
            rows.append({
                "part": part, "config": key[0].upper(), "weights": weights, "ratio": ratio,
                "ratio_of": f"w_{code}/w_P", "copies": "", **_head_cols(fr, key),
            })  # fmt: skip
    for tasks, strategy, mine, _, weights in fr.twins:
        rows.append({
            "part": "held fixed", "config": tasks.upper(), "weights": weights,
            "ratio": math.nan, "ratio_of": "", "copies": f"{tasks.upper()}-{strategy.upper()}",
            **_head_cols(fr, mine),
        })  # fmt: skip
    return pd.DataFrame(rows)


def _simultaneous(df: int, k: int) -> float:
    """The two-sided t quantile that keeps 95 % coverage over ``k`` intervals at once (Bonferroni)."""
    return stats.t_quantile(1.0 - (1.0 - stats.LEVEL) / (2 * k), df)


def _change(e: Estimates, key, base, q: float, level: float) -> Contrast:
    c, b = e.configs.loc[[key]].iloc[0], e.configs.loc[[base]].iloc[0]
    var = e.change_var(key, base)
    return Contrast(stats.change_interval(b.y - c.y, var, q), var, e.spread.df, level)


def _name(key) -> str:
    tasks, w = key
    if w == "ew":
        return f"{tasks.upper()}-EW"
    return f"{tasks.upper()} {w.removeprefix('static ')}"


def _beats_every(fr: Front, strategy: str, head: str) -> dict | None:
    e = fr.est.get(head)
    claim = f"{strategy.upper()} beats every fixed weighting of PH ({head}; fixed weight front)"
    mine = ("ph", strategy)
    pts = [(r, k) for r, k in fr.ph if e is not None and k in e.configs.index]
    if e is None or mine not in e.configs.index or len(pts) < 2:
        return None
    k = len(pts)
    ratio, best = min(pts, key=lambda p: e.configs.loc[[p[1]]].iloc[0].y)
    q = _simultaneous(e.spread.df, k)
    level = 1.0 - (1.0 - stats.LEVEL) / k
    evidence = (
        f"{head}; PH-{strategy.upper()} vs the front's best of {k} fixed weightings for {head} "
        f"(w_H/w_P = {ratio:g}); interval simultaneous over the {k} (Bonferroni quantile {q:.2f} "
        f"instead of {e.q:.2f}): the best cell's luck is paid for"
    )
    return row(claim, evidence, _change(e, mine, best, q, level), "better")


def _gains_nothing(fr: Front, strategy: str) -> dict | None:
    claim = f"{strategy.upper()} gains nothing over its own weights held fixed (fixed weight twin)"
    terms = []
    for tasks, s, twin, mine, _ in fr.twins:
        if s != strategy:
            continue
        for head, e in fr.est.items():
            if twin in e.configs.index and mine in e.configs.index:
                c, b = e.configs.loc[[mine]].iloc[0], e.configs.loc[[twin]].iloc[0]
                terms.append((f"{tasks.upper()} {head}", b.y - c.y, e.change_var(mine, twin), e.spread.df))
    if not terms:
        return None
    n = len(terms)
    d = sum(t[1] for t in terms) / n
    var = sum(t[2] for t in terms) / n**2
    df = min(t[3] for t in terms)
    c = Contrast(stats.change_interval(d, var, stats.t_quantile(0.5 + stats.LEVEL / 2, df)), var, df)
    evidence = (
        f"{strategy.upper()} vs its mean weights held fixed; {', '.join(t[0] for t in terms)}; "
        "the mean log ratio (positive: the strategy scores lower)"
    )
    return row(claim, evidence, c, "none")


def _s_hurts_p(fr: Front) -> dict | None:
    claim = "S hurts P at every fixed weight (fixed weight front)"
    e = fr.est.get("P")
    if e is None or e.base is None:
        return None
    pts = [(r, k) for r, k in fr.ps if k in e.configs.index]
    if len(pts) < 2:
        return None
    k = len(pts)
    q = _simultaneous(e.spread.df, k)
    level = 1.0 - (1.0 - stats.LEVEL) / k
    each = {p: _change(e, p[1], e.base, q, level) for p in pts}
    contra = [p for p, c in each.items() if verdict("worse_every", c.ci) == "contradicted"]
    which = max(contra or each, key=lambda p: each[p].ci.hi)
    evidence = (
        f"P; {k} weights of S vs single-task P (w_S/w_P {', '.join(f'{r:g}' for r, _ in pts)}), "
        f"simultaneous (Bonferroni quantile {q:.2f}); effect: w_S/w_P = {which[0]:g}, the one that decides"
    )
    return row(claim, evidence, each[which], "worse_every")


def front_claims(fr: Front) -> list[dict]:
    """The front's rows of ``claims.csv`` (none without front cells)."""
    strategies = [s for s in DYNAMIC if any(t[1] == s for t in fr.twins) or ("ph", s) in _keys(fr)]
    rows = [_beats_every(fr, s, h) for s in strategies for h in HEADS]
    rows += [_gains_nothing(fr, s) for s in strategies]
    rows.append(_s_hurts_p(fr))
    return [r for r in rows if r is not None]


def _keys(fr: Front) -> set:
    return set().union(*(set(e.configs.index) for e in fr.est.values())) if fr.est else set()
