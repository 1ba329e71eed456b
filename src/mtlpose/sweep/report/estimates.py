"""Per-configuration estimates of one pose head: what every interval of the report is computed from.

A *configuration* is a task set and a strategy (the strategy dropped for a single-task set, which is
the same under all of them); the grid trains most with one seed and a calibration subset with more.
For each configuration: the mean over its seeds of the log median SPEED (``y``) and the test-image
variance of that mean (``v_img``, bootstrap). With the pooled seed spread σ² of the head
(:class:`mtlpose.sweep.report.stats.SeedSpread`) a configuration's interval is ``y ± q sqrt(σ²/n + v_img)``
and a change ``log(baseline/cell) ± q sqrt(σ² (1/n_c + 1/n_b) + v_pair)``, v_pair from the paired
bootstrap of the seeds both sides share; q is the t quantile of σ²'s degrees of freedom.

Grid cells are the FINISHED runs without ``stop_after`` (check cells, e.g. the early-stopped network
of the power check, have it) and without fixed weights (the front's cells, scored beside them by
:mod:`mtlpose.sweep.report.front`). Everything here takes DataFrames and never touches MLflow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from mtlpose import runs
from mtlpose.sweep.report import stats

__all__ = ["Estimates", "aa_pairs", "config_key", "config_name", "grid_cells", "power_checks"]


def config_key(row) -> tuple[str, str]:
    """(tasks, weighting) of a cells row; a single-task configuration has no strategy ("")."""
    return (row.tasks, "" if row.single_task else row.weighting)


def grid_cells(cells: pd.DataFrame) -> pd.DataFrame:
    """The FINISHED cells of the grid (not its check cells, nor fixed-weight cells: the front's,
    :mod:`mtlpose.sweep.report.front`)."""
    if cells.empty:
        return cells
    check = cells[runs.STOP_AFTER].fillna("").astype(str) != "" if runs.STOP_AFTER in cells else False
    fixed = cells[runs.FIXED_WEIGHTS].fillna("") != "" if runs.FIXED_WEIGHTS in cells else False
    return cells[(cells.status == "FINISHED") & ~check & ~fixed]


def _alone(cells: pd.DataFrame, code: str) -> bool:
    """Whether cells are a single-task configuration of task ``code`` (their ``task_meta`` tags)."""
    return bool(cells.single_task.iloc[0]) and set(runs.read_task_meta(cells.task_meta.iloc[0])) == {code}


def _scores(images: dict[str, pd.DataFrame], run_id: str, head: str) -> np.ndarray | None:
    df = images.get(run_id)
    col = runs.per_image_column(head)
    return None if df is None or col not in df else df[col].dropna().to_numpy()


def _interaction(xs: list[np.ndarray | None]) -> float:
    """Half the mean paired bootstrap variance of consecutive seeds' log medians (0 without scores)."""
    pairs = [(a, b) for a, b in zip(xs[:-1], xs[1:], strict=True) if a is not None and b is not None]
    pairs = [(a, b) for a, b in pairs if a.size == b.size]
    return float(np.mean([stats.paired_log_ratio_var(a, b) for a, b in pairs])) / 2 if pairs else 0.0


def _spread(configs: pd.DataFrame, exclude=()) -> stats.SeedSpread:
    kept = [r for k, r in configs.iterrows() if k not in set(exclude)] if not configs.empty else []
    return stats.SeedSpread([list(r["medians"].values()) for r in kept], [r["v_int"] for r in kept])


@dataclass
class Estimates:
    """One head's configurations (index: (tasks, weighting)) and its seed spread."""

    head: str
    configs: pd.DataFrame  # single_task, n, y, v_img, runs ({seed: run_id}), medians ({seed: median})
    spread: stats.SeedSpread
    images: dict[str, pd.DataFrame]
    base: tuple[str, str] | None = None  # the head's single-task configuration, when the grid has it
    _run_var: dict = field(default_factory=dict, repr=False)

    @classmethod
    def of(cls, cells: pd.DataFrame, images: dict[str, pd.DataFrame], head: str) -> Estimates:
        """From the grid cells (:meth:`without` leaves a configuration out of the seed spread)."""
        col = runs.test_key(head)
        grid = grid_cells(cells)
        rows, base = {}, None
        if col in grid:
            for key, g in grid[grid[col].notna()].groupby(grid.apply(config_key, axis=1)):
                g = g.drop_duplicates(runs.SEED)
                if _alone(g, runs.output_code(head)):
                    base = key
                xs = [_scores(images, run, head) for run in g.run_id]
                v = [stats.log_median_var(x) for x in xs if x is not None]
                rows[key] = {
                    runs.SINGLE_TASK: bool(g.single_task.iloc[0]),
                    "n": len(g),
                    "y": float(np.log(g[col].to_numpy()).mean()),
                    # the variance of a mean over n seeds' medians; no per-image scores: no image term
                    "v_img": float(np.mean(v)) / len(g) if v else 0.0,
                    "runs": dict(zip(g.seed, g.run_id, strict=True)),
                    "medians": dict(zip(g.seed, g[col], strict=True)),
                    # where two seeds' networks err on different images: half their paired variance
                    "v_int": _interaction(xs),
                }
        configs = pd.DataFrame.from_dict(rows, orient="index")
        return cls(head, configs, _spread(configs), images, base)

    def without(self, key) -> Estimates:
        """The same estimates with the seed spread of the other configurations (leave ``key`` out)."""
        return Estimates(self.head, self.configs, _spread(self.configs, [key]), self.images, self.base)

    @property
    def q(self) -> float:
        return self.spread.quantile()

    def interval(self, key) -> stats.Interval:
        """The configuration's median SPEED (geometric mean over its seeds) with its interval."""
        c = self.configs.loc[[key]].iloc[0]
        half = self.q * math.sqrt(self.spread.var / c.n + c.v_img)
        return stats.Interval(math.exp(c.y), math.exp(c.y - half), math.exp(c.y + half))

    def run_interval(self, run_id: str, median: float) -> stats.Interval:
        """One run's median with the interval of a one-seed configuration (seed and test images)."""
        if run_id not in self._run_var:  # the cell table and the MLflow bounds ask for the same runs
            x = _scores(self.images, run_id, self.head)
            self._run_var[run_id] = stats.log_median_var(x) if x is not None else 0.0
        var = self.spread.var + self._run_var[run_id]
        half = self.q * math.sqrt(var)
        return stats.Interval(median, median * math.exp(-half), median * math.exp(half))

    def change(self, key, base) -> stats.Interval:
        """% change of configuration ``key`` against ``base`` (positive = ``key`` scores lower)."""
        c, b = self.configs.loc[[key]].iloc[0], self.configs.loc[[base]].iloc[0]
        return stats.change_interval(b.y - c.y, self._change_var(c, b), self.q)

    def change_var(self, key, base) -> float:
        """The variance of :meth:`change`'s log ratio."""
        return self._change_var(self.configs.loc[[key]].iloc[0], self.configs.loc[[base]].iloc[0])

    def _change_var(self, c, b) -> float:
        paired = []
        for seed in set(c.runs) & set(b.runs):
            xc, xb = (_scores(self.images, r.runs[seed], self.head) for r in (c, b))
            if xc is not None and xb is not None and xc.size == xb.size:
                paired.append(stats.paired_log_ratio_var(xc, xb))
        v_img = float(np.mean(paired)) / len(paired) if paired else c.v_img + b.v_img
        return self.spread.var * (1.0 / c.n + 1.0 / b.n) + v_img


def _pair_row(est: Estimates, config: str, seeds, ids, medians) -> dict:
    """Two runs scored like two one-seed configurations (paired over the test images)."""
    a, b = (pd.Series({"n": 1, "y": math.log(medians[s]), "v_img": 0.0, "runs": {0: ids[s]}}) for s in seeds)
    # v_img 0: the paired bootstrap of the two runs (both have per-image scores) gives the image part
    ci = stats.change_interval(a.y - b.y, est._change_var(b, a), est.q)
    return {
        "config": config,
        "head": est.head,
        "seed_a": int(seeds[0]),
        "seed_b": int(seeds[1]),
        "estimate": ci.estimate,
        "lo": ci.lo,
        "hi": ci.hi,
        "declared": ci.excludes(0.0),
        "spread_df": est.spread.df,
    }


def aa_pairs(cells: pd.DataFrame, images: dict[str, pd.DataFrame], heads) -> pd.DataFrame:
    """A/A check: for every configuration with two or more seeds, its first two seeds compared as a
    strategy-vs-strategy or task-vs-baseline change is compared, the seed spread taken from the
    *other* configurations (leave one out, so no pair judges itself). ``declared``: the interval
    excludes 0, i.e. the report would call two seeds of one configuration different."""
    rows = []
    for head in heads:
        full = Estimates.of(cells, images, head)
        for key, c in full.configs[full.configs.n > 1].iterrows() if not full.configs.empty else ():
            est = full.without(key)
            seeds = sorted(c.runs)[:2]
            rows.append(_pair_row(est, config_name(key), seeds, c.runs, c.medians))
    return pd.DataFrame(rows)


def power_checks(cells: pd.DataFrame, images: dict[str, pd.DataFrame], heads) -> pd.DataFrame:
    """Power: every check cell (the network stopped after ``stop_after`` of the schedule) against the
    grid cell it stopped early (same tasks, strategy and seed), scored like any change: a loss known
    to be real, which the report must declare. ``estimate`` < 0: the stopped network scores worse."""
    rows = []
    if cells.empty or runs.STOP_AFTER not in cells:
        return pd.DataFrame(rows)
    checks = cells[(cells.status == "FINISHED") & (cells.stop_after.fillna("").astype(str) != "")]
    grid = grid_cells(cells)
    for head in heads:
        col = runs.test_key(head)
        if col not in cells:
            continue
        est = Estimates.of(cells, images, head)
        for _, r in checks[checks[col].notna()].iterrows():
            full = grid[(grid.tasks == r.tasks) & (grid.weighting == r.weighting) & (grid.seed == r.seed)]
            full = full[full[col].notna()]
            if full.empty:
                continue
            f = full.iloc[0]
            run_ids, medians = {0: f.run_id, 1: r.run_id}, {0: float(f[col]), 1: float(r[col])}
            name = f"{config_name(config_key(r))}, {r.stop_after} of the schedule vs all of it"
            row = _pair_row(est, name, (0, 1), run_ids, medians)
            rows.append({k: v for k, v in row.items() if k not in ("seed_a", "seed_b")})
    return pd.DataFrame(rows)


def config_name(key) -> str:
    """A configuration's name in the report: PH-DWA, P."""
    tasks, weighting = key
    return tasks.upper() + (f"-{weighting.upper()}" if weighting else "")
