"""The report's numbers, from the cells' DataFrame (:func:`mtlpose.sweep.report.query.cells`) and
the per-image scores; nothing here touches MLflow.

Which heads are compared comes from the runs themselves: each run's ``task_meta`` tag says which of
its tasks produce a pose and each task's headline metric.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from mtlpose import runs
from mtlpose.sweep.report.claims import PAPER_TABLE3, claims_table
from mtlpose.sweep.report.estimates import Estimates, grid_cells

__all__ = [
    "bounds",
    "changes",
    "claims",
    "domains_of",
    "failure_medians",
    "pose_heads",
    "qualitative_cell",
    "strategy_order",
    "table3",
    "tasks_of",
]

nan = float("nan")


def tasks_of(cells: pd.DataFrame) -> dict[str, dict]:
    """{code: {pose, headline, higher_is_better}} over every cell's ``task_meta``. Order: the tasks
    of the cell with the most pose heads (then the most tasks) first, in its configuration's order
    (PHBS: P, H)."""
    metas = [runs.read_task_meta(t) for t in cells.get(runs.TASK_META, pd.Series(dtype=str)).dropna()]
    metas.sort(key=lambda m: (-sum(v.get("pose", False) for v in m.values()), -len(m)))
    meta: dict[str, dict] = {}
    for m in metas:
        for code, v in m.items():
            meta.setdefault(code, v)
    return meta


def domains_of(cells: pd.DataFrame) -> list[str]:
    """The named test domains of the sweep's runs (SPEED+: lightbox, sunlamp), [] for one test set."""
    tags = cells.get(runs.TEST_DOMAINS, pd.Series(dtype=str)).dropna()
    return next((runs.split_domains(t) for t in tags if t), [])


def pose_heads(cells: pd.DataFrame) -> list[str]:
    """The pose outputs compared: the codes of the tasks that produce a pose (the paper's grid: P,
    H), or with test domains each code's ``<domain>/<code>``, domains side by side."""
    return runs.pose_outputs(tasks_of(cells), domains_of(cells))


def column(cells: pd.DataFrame, key: str) -> pd.Series:
    """A metric's column (NaN where no cell logged it)."""
    return cells[key] if key in cells else pd.Series(nan, index=cells.index)


def failure_medians(cells: pd.DataFrame) -> dict[str, tuple[int, int]]:
    """{head: (cells whose median SPEED is the failure value, cells with that head)}, heads with any."""
    out = {}
    for head in pose_heads(cells):
        v = column(cells, runs.test_key(head)).dropna()
        n = int(np.isclose(v, runs.failure_speed(), rtol=0, atol=1e-6).sum())
        if n:
            out[head] = (n, len(v))
    return out


def _table3_row(head: str, est: Estimates, base: pd.DataFrame) -> dict:
    ci = est.interval(est.base)
    paper = PAPER_TABLE3.get(runs.output_code(head), (nan, nan))
    return {
        "model": head,
        "median": ci.estimate,
        "lo": ci.lo,
        "hi": ci.hi,
        "iqr": float(base[runs.test_key(head, "speed_iqr")].mean()),
        "failures": float(column(base, runs.test_key(head, "failures")).mean()),
        "prior": float(column(base, runs.prior_key(head)).mean()),
        "untrained": float(column(base, runs.untrained_key(head)).mean()),
        "seeds": len(base),
        "paper_median": paper[0],
        "paper_iqr": paper[1],
    }


def table3(estimates: dict[str, Estimates], cells: pd.DataFrame) -> pd.DataFrame:
    """Each single-task pose head: median SPEED (the geometric mean over its seeds) with its interval
    (seeds and test images), IQR, failures, the references and the paper's Table 3 beside it."""
    rows = []
    grid = grid_cells(cells)
    for head, est in estimates.items():
        key = est.base
        if key is None:
            continue
        base = grid[grid.single_task & (grid.tasks == key[0])]
        base = base[base[runs.test_key(head)].notna()].drop_duplicates(runs.SEED)
        rows.append(_table3_row(head, est, base))
    return pd.DataFrame(rows)


def changes(est: Estimates) -> pd.DataFrame:
    """% change of the head's SPEED median vs its single-task baseline, per (tasks, weighting), with
    the interval of :meth:`Estimates.change` (seeds and the paired test images). ``significant``: the
    interval excludes 0. Also the configuration's median and its interval."""
    base = est.base
    rows = []
    if base is None:
        return pd.DataFrame(rows)
    for key, c in est.configs[~est.configs.single_task.astype(bool)].iterrows():
        ci, med = est.change(key, base), est.interval(key)
        rows.append(
            {
                runs.TASKS: key[0],
                runs.WEIGHTING: key[1],
                "change_pct": ci.estimate,
                "lo": ci.lo,
                "hi": ci.hi,
                "seeds": int(c.n),
                "significant": ci.excludes(0.0),
                "median": med.estimate,
                "median_lo": med.lo,
                "median_hi": med.hi,
            }
        )
    return pd.DataFrame(rows)


def claims(est: dict[str, Estimates], domains: list[str]) -> pd.DataFrame:
    """The claims table of the P and H outputs (with test domains: one block per domain)."""
    blocks = []
    for domain in domains or [""]:
        mine = {code: est[out] for code in ("P", "H") if (out := runs.output(code, domain)) in est}
        if mine:
            df = claims_table(mine)
            if domain:
                df.insert(0, "domain", domain)
            blocks.append(df)
    return pd.concat(blocks, ignore_index=True) if blocks else pd.DataFrame()


def strategy_order(grid: list[str]):
    """Sort key: the strategies in the grid's order, others alphabetically after them."""

    def key(name: str) -> tuple[int, str]:
        return (grid.index(name) if name in grid else len(grid), name)

    return key


def qualitative_cell(cells: pd.DataFrame, order) -> pd.Series | None:
    """The finished cell with the most tasks under the first strategy of the grid (PHBS-EW)."""
    done = grid_cells(cells)
    if done.empty:
        return None
    key = done.apply(lambda r: (-len(r.tasks), order(r.weighting), r.tasks, r.seed), axis=1)
    return done.loc[key.sort_values().index[0]]


def run_interval(cells: pd.DataFrame, i, head: str, est: Estimates | None) -> tuple[float, float, float]:
    """A cell's median of ``head`` with its one-seed interval (seed and test images); NaN without."""
    v = float(column(cells, runs.test_key(head)).at[i])
    if math.isnan(v) or est is None:
        return (v, nan, nan)
    return tuple(est.run_interval(cells.at[i, "run_id"], v))


def bounds(cells: pd.DataFrame, est: dict[str, Estimates]) -> pd.DataFrame:
    """Each FINISHED cell's interval of every head it scored (run_id, head, lo, hi)."""
    rows = []
    if cells.empty:
        return pd.DataFrame(rows)
    for i in cells.index[cells.status == "FINISHED"]:
        for head, e in est.items():
            v, lo, hi = run_interval(cells, i, head, e)
            if not math.isnan(v):
                rows.append({"run_id": cells.at[i, "run_id"], "head": head, "lo": lo, "hi": hi})
    return pd.DataFrame(rows)
