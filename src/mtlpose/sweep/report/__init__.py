"""The sweep report, built from MLflow (never from process memory): the paper's Table 3, Fig. 3-5.

Reads the children of one sweep's parent run, so it works the same for every launcher, for a
relaunched (partly reused) sweep and for a grid narrowed on the command line. Writes Markdown, HTML,
CSV and PNG files to disk and logs them to the parent run. A pipeline: :mod:`.query` reads the runs
as DataFrames (the only part that talks to MLflow), :mod:`.tables` computes the numbers,
:mod:`.figures` draws them and :mod:`.page` writes the page.

Which heads are compared comes from the runs themselves: each run's ``task_meta`` tag (written from
the task objects, :func:`mtlpose.runs.task_meta`) says which of its tasks produce a pose and each
task's headline metric; the strategies keep the order of the sweep's grid (the parent's
``grid/weighting`` tag). In the paper's grid the pose heads are P and H:

* Header: what was trained (profile, pose distribution, input, backbone and weights, steps) and
  every head's cells against the label prior (the score of ignoring the image).
* Table 3: median [95 % interval], IQR and failures of each single-task pose network, beside the
  label prior and, where scored, the untrained network.
* Fig. 3, 4, ...: % change of each pose head's SPEED median in every configuration with it relative
  to its single-task baseline, grouped by strategy; positive = better (lower score), as in the
  paper; ``*`` where the interval excludes zero.
* The qualitative figure of the cell with the most tasks under the grid's first strategy (the
  paper's Fig. 5: PHBS-EW), logged by that run.
* Every cell: each pose head's median, its failures, and every other task's headline metric.
* Intervals (:mod:`mtlpose.sweep.report.estimates`, :mod:`mtlpose.sweep.report.stats`): on the log median, the
  test-image variance (bootstrap of each run's per-image CSV, paired for the changes) plus the seed
  variance pooled over the configurations trained with several seeds, divided by a configuration's
  seeds; the t quantile of that pooled spread's degrees of freedom. A one-seed cell's interval holds
  both parts too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from mtlpose import runs
from mtlpose.sweep.report import figures, front, page, query, tables
from mtlpose.sweep.report.estimates import Estimates, aa_pairs, power_checks
from mtlpose.sweep.report.page import write_html
from mtlpose.sweep.report.tables import pose_heads

__all__ = ["Report", "build", "main", "pose_heads", "write_html"]


@dataclass
class Report:
    cells: pd.DataFrame
    table3: pd.DataFrame
    # head -> rows (tasks, weighting): change_pct, lo, hi, seeds, significant
    changes: dict[str, pd.DataFrame]
    files: list[Path]
    profile: dict[str, str]


def _csv(out: Path, files: list[Path], **frames: pd.DataFrame) -> None:
    for name, df in frames.items():
        df.to_csv(out / f"{name}.csv", index=False)
        files.append(out / f"{name}.csv")


def _figures(out: Path, ch: dict[str, pd.DataFrame], t3: pd.DataFrame, order, files: list[Path]) -> list[str]:
    """Fig. 3, 4, ...: each pose head's % changes as a CSV, a table and a figure."""
    parts = []
    t3i = t3.set_index("model") if not t3.empty else t3
    for fig_no, (head, df) in enumerate(ch.items(), start=3):
        stem = f"fig{fig_no}_{head.replace('/', '-')}_change"  # lightbox/H -> lightbox-H
        _csv(out, files, **{stem: df})
        png = None
        if not df.empty and head in t3i.index:
            png = out / f"{stem}.png"
            figures.plot_changes(df, head, png, t3i.loc[head, "median"], t3i.loc[head, "prior"], order)
            files.append(png)
        parts += page.figure_section(fig_no, head, df, order, png.name if png else None)
    return parts


def _qualitative(client, cells: pd.DataFrame, out: Path, order, files: list[Path]) -> list[str]:
    row = tables.qualitative_cell(cells, order)
    if row is None:
        return []
    png = query.fetch_figure(client, row, out / f"qualitative_{row.tasks}_{row.weighting}.png")
    if png is None:
        return []
    files.append(png)
    return page.qualitative_section(png)


# the record's columns of the cells that cells.csv leaves out (the front's are in front.csv)
_RECORD_ONLY = (
    "start_time",
    runs.CONFIG_HASH,
    runs.DATA_HASH,
    runs.FIXED_WEIGHTS,
    runs.HELD_OF,
    runs.HELD_FROM,
)


def _front(
    client, exp_id, cells, images, heads, out: Path, files: list[Path]
) -> tuple[list[dict], list[str]]:
    """The fixed-weight front, when the experiment has front cells on the grid's data: front.csv,
    its figure and its section; its claims' rows."""
    cells_f = query.front_cells(client, exp_id, cells)
    if cells_f.empty:
        return [], []
    images.update(query.per_image_scores(client, cells_f))
    fr = front.of(cells, cells_f, images, heads)
    if fr.empty:
        return [], []
    table = front.front_table(fr)
    _csv(out, files, front=table)
    png = None
    if "P" in fr.est and "H" in fr.est and fr.ph:
        png = out / "fig_front.png"
        figures.plot_front(fr, png)
        files.append(png)
    return front.front_claims(fr), page.front_section(table, png.name if png else None)


def build(client, exp_id: str, parent_id: str, out_dir: Path, log_to_parent: bool = True) -> Report:
    """Build every table and figure of one sweep into ``out_dir`` (and onto the parent run), with
    the experiment's fixed-weight front when it has one on the sweep's data."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cells = query.cells(client, exp_id, parent_id)
    images = query.per_image_scores(client, cells)
    profile = query.profile_of(client, cells)
    order = tables.strategy_order(query.grid_order(client, parent_id))
    heads = tables.pose_heads(cells)
    est = {head: Estimates.of(cells, images, head) for head in heads}
    t3 = tables.table3(est, cells)
    ch = {head: tables.changes(est[head]) for head in heads}
    checks = {"aa": aa_pairs(cells, images, heads), "power": power_checks(cells, images, heads)}
    claims = tables.claims(est, tables.domains_of(cells))
    files: list[Path] = []
    front_rows, front_parts = _front(client, exp_id, cells, images, heads, out, files)
    if front_rows:
        claims = pd.concat([claims, pd.DataFrame(front_rows)], ignore_index=True)
    table = cells.drop(columns=[c for c in _RECORD_ONLY if c in cells])
    _csv(out, files, cells=table, table3=t3, aa=checks["aa"], power=checks["power"], claims=claims)
    parts = page.header(parent_id, cells, profile) + page.claims_section(claims) + page.floor_section(cells)
    parts += page.caveats(tables.failure_medians(cells))
    parts += page.intervals_section(est, checks, max((len(v) for v in images.values()), default=0))
    parts += page.table3_section(t3) + _figures(out, ch, t3, order, files)
    parts += front_parts + page.strategies_section(cells, order)
    if not cells.empty:
        parts += ["\n## All cells (test median SPEED [95 % CI])\n", page.md(page.cells_table(cells, est))]
    parts += _qualitative(client, cells, out, order, files) + page.status_section(cells)
    (out / runs.REPORT_MD).write_text("\n".join(parts))
    write_html(out / runs.REPORT_MD, out / runs.REPORT_HTML)
    files[:0] = [out / runs.REPORT_MD, out / runs.REPORT_HTML]
    if log_to_parent:
        query.log_files(client, parent_id, files)
        query.log_bounds(client, tables.bounds(cells, est))
    return Report(cells, t3, ch, files, profile)


def main() -> None:
    """``mtlpose-report``: the report of a sweep (by default the experiment's latest)."""
    from mtlpose.sweep.report.cli import app

    app()
