"""The sweep report, built from MLflow (never from process memory): the paper's Table 3, Fig. 3-5.

Reads the children of one sweep's parent run, so it works the same for every launcher, for a
relaunched (partly reused) sweep and for a grid narrowed on the command line. Writes Markdown, CSV
and PNG files to disk and logs them to the parent run.

* Table 3: median and IQR of the SPEED score of the single-task P and H networks.
* Fig. 3 / Fig. 4: % change of the P (H) SPEED median of every configuration with P (H) relative to
  the single-task baseline, grouped by strategy; positive = better (lower score), as in the paper.
* Fig. 5: the qualitative figure of the PHBS-EW model (logged by that run).
* With several seeds: mean and 95 % t-interval across seeds; changes whose interval contains zero
  are marked "n.s." (not distinguishable from zero).
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from mtlpose.sweep import tracking

log = logging.getLogger(__name__)

HEADS = ("P", "H")
QUALITATIVE_CELL = ("phbs", "ew")
QUALITATIVE_DIR = "figures"
PAPER_ORDER = ("ew", "rlw", "dwa", "gradnorm")
SUMMARY_METRICS = [
    f"test/{h}/{m}"
    for h in HEADS
    for m in ("speed_median", "speed_iqr", "rot_deg_median", "trans_m_median", "failures")
]


# SPEED of a failed image (rotation error pi, zero translation: relative error 1); a median equal to
# it means more than half of the test images failed.
FAILURE_SPEED = float(np.pi) + 1.0


def failure_medians(cells: pd.DataFrame) -> dict[str, tuple[int, int]]:
    """{head: (cells whose median SPEED is the failure value, cells with that head)}, heads with any."""
    out = {}
    for head in HEADS:
        col = f"test/{head}/speed_median"
        if col in cells:
            v = cells[col].dropna()
            n = int(np.isclose(v, FAILURE_SPEED, rtol=0, atol=1e-6).sum())
            if n:
                out[head] = (n, len(v))
    return out


@dataclass
class Report:
    cells: pd.DataFrame
    table3: pd.DataFrame
    changes: dict[str, pd.DataFrame]  # head -> rows (tasks, weighting): mean, lo, hi, n, significant
    files: list[Path]


def cells_frame(client, exp_id: str, parent_id: str) -> pd.DataFrame:
    """One row per child run: tags, status, duration and the final test metrics."""
    rows = []
    for r in tracking.children(client, exp_id, parent_id):
        t, m = r.data.tags, r.data.metrics
        end = r.info.end_time or r.info.start_time
        rows.append(
            {
                "run_id": r.info.run_id,
                "tasks": t.get("tasks", "?"),
                "weighting": t.get("weighting", "?"),
                "seed": int(t.get("seed", 0)),
                "single_task": t.get("single_task") == "true",
                "status": r.info.status,
                "reused_from": t.get("reused_from", ""),
                "error": t.get("error", ""),
                "wall_s": 0.0 if t.get("reused_from") else (end - r.info.start_time) / 1000.0,
                **{k: v for k, v in m.items() if k.startswith("test/")},
            }
        )
    df = pd.DataFrame(rows)
    if not df.empty:
        df = df.sort_values(["tasks", "weighting", "seed"]).reset_index(drop=True)
    return df


def _ci(values: np.ndarray) -> tuple[float, float, float]:
    """Mean and 95 % t-interval (the interval collapses to the mean for one value)."""
    from scipy import stats

    n = len(values)
    mean = float(np.mean(values))
    if n < 2:
        return mean, mean, mean
    half = float(stats.t.ppf(0.975, n - 1) * np.std(values, ddof=1) / math.sqrt(n))
    return mean, mean - half, mean + half


def table3(cells: pd.DataFrame) -> pd.DataFrame:
    """Median and IQR of the single-task P and H networks (means over seeds, with the seed count)."""
    rows = []
    if cells.empty:
        return pd.DataFrame(rows)
    ok = cells[(cells.status == "FINISHED") & cells.single_task]
    for head in HEADS:
        col = f"test/{head}/speed_median"
        if col not in ok:
            continue
        base = ok[ok[col].notna()].drop_duplicates("seed")
        if base.empty:
            continue
        rows.append(
            {
                "model": head,
                "median": float(base[col].mean()),
                "iqr": float(base[f"test/{head}/speed_iqr"].mean()),
                "seeds": len(base),
            }
        )
    return pd.DataFrame(rows)


def changes(cells: pd.DataFrame, head: str) -> pd.DataFrame:
    """% change of ``head``'s SPEED median vs its single-task baseline, per (tasks, weighting)."""
    col = f"test/{head}/speed_median"
    if cells.empty or col not in cells:
        return pd.DataFrame()
    ok = cells[(cells.status == "FINISHED") & cells[col].notna()]
    base = ok[ok.single_task].drop_duplicates("seed").set_index("seed")[col]
    rows = []
    for (tasks, weighting), g in ok[~ok.single_task].groupby(["tasks", "weighting"]):
        pairs = zip(g.seed, g[col], strict=True)
        pct = np.array([100.0 * (base[s] - v) / base[s] for s, v in pairs if s in base.index])
        if len(pct) == 0:
            continue
        mean, lo, hi = _ci(pct)
        rows.append(
            {
                "tasks": tasks,
                "weighting": weighting,
                "change_pct": mean,
                "lo": lo,
                "hi": hi,
                "seeds": len(pct),
                "significant": bool(len(pct) < 2 or lo > 0 or hi < 0),
            }
        )
    return pd.DataFrame(rows)


def _strategy_order(name: str) -> tuple[int, str]:
    """The paper's strategies first, in its order; others alphabetically after them."""
    return (PAPER_ORDER.index(name) if name in PAPER_ORDER else len(PAPER_ORDER), name)


def _plot_changes(df: pd.DataFrame, head: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = sorted(df.tasks.unique(), key=lambda s: (-len(s), s))
    strategies = sorted(df.weighting.unique(), key=_strategy_order)
    width = 0.8 / max(len(strategies), 1)
    fig, ax = plt.subplots(figsize=(max(4.5, 1.5 + 0.9 * len(configs)), 3.6))
    for i, w in enumerate(strategies):
        sub = df[df.weighting == w].set_index("tasks").reindex(configs)
        x = np.arange(len(configs)) + (i - (len(strategies) - 1) / 2) * width
        err = None
        if (sub.seeds > 1).any():
            err = np.vstack([sub.change_pct - sub.lo, sub.hi - sub.change_pct])
        bars = ax.bar(x, sub.change_pct, width, yerr=err, capsize=2, label=w.upper())
        for bar, sig in zip(bars, sub.significant.fillna(True), strict=True):
            if not sig:
                bar.set_hatch("//")
                bar.set_alpha(0.5)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(np.arange(len(configs)), [c.upper() for c in configs])
    ax.set_ylabel(f"% change of {head} SPEED median\n(positive = better)")
    ax.set_title(f"{head}: change vs single-task {head}")
    ax.legend(fontsize=8, ncols=min(len(strategies), 4))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _md(df: pd.DataFrame, floatfmt: str = ".4f") -> str:
    if df.empty:
        return "_none_\n"
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        cells = [format(v, floatfmt) if isinstance(v, float) else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _change_table(df: pd.DataFrame) -> pd.DataFrame:
    """Pivot: configurations x strategies, '+12.3' or '+12.3 [lo, hi] n.s.'."""
    if df.empty:
        return df

    def fmt(r):
        s = f"{r.change_pct:+.1f}"
        if r.seeds > 1:
            s += f" [{r.lo:+.1f}, {r.hi:+.1f}]"
        return s + ("" if r.significant else " n.s.")

    out = df.assign(cell=df.apply(fmt, axis=1)).pivot(index="tasks", columns="weighting", values="cell")
    out = out.reindex(sorted(out.index, key=lambda s: (-len(s), s)))
    out = out[sorted(out.columns, key=_strategy_order)]
    out.index = [i.upper() for i in out.index]
    return out.reset_index(names="config").fillna("")


def _fetch_qualitative(client, cells: pd.DataFrame, out: Path) -> Path | None:
    if cells.empty:
        return None
    hit = cells[
        (cells.tasks == QUALITATIVE_CELL[0])
        & (cells.weighting == QUALITATIVE_CELL[1])
        & (cells.status == "FINISHED")
    ]
    if hit.empty:
        return None
    row = hit.iloc[0]
    run_id = row.reused_from or row.run_id
    try:
        arts = [a.path for a in client.list_artifacts(run_id, QUALITATIVE_DIR) if a.path.endswith(".png")]
    except Exception as e:  # noqa: BLE001 - a missing artifact store should not sink the report
        log.warning("cannot list artifacts of %s: %s", run_id, e)
        return None
    if not arts:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        local = Path(client.download_artifacts(run_id, arts[0], tmp))
        dest = out / "fig5_qualitative_phbs_ew.png"
        dest.write_bytes(local.read_bytes())
    return dest


def build(client, exp_id: str, parent_id: str, out_dir: Path, log_to_parent: bool = True) -> Report:
    """Build every table and figure of one sweep into ``out_dir`` (and onto the parent run)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cells = cells_frame(client, exp_id, parent_id)
    t3 = table3(cells)
    ch = {head: changes(cells, head) for head in HEADS}
    files = []
    cells.to_csv(out / "cells.csv", index=False)
    t3.to_csv(out / "table3.csv", index=False)
    files += [out / "cells.csv", out / "table3.csv"]
    parts = ["# Sweep report\n", f"Parent run `{parent_id}`; {len(cells)} cells.\n"]
    for head, (n, total) in failure_medians(cells).items():
        parts.append(
            f"> **Caveat:** in {n} of {total} cells the {head} median SPEED is the failure value "
            f"π + 1 = {FAILURE_SPEED:.4f}: more than half of their test images are failures (no pose), "
            f"so {head}'s medians and its % changes there say nothing about the methods.\n"
        )
    parts += ["## Table 3: single-task SPEED score (test set)\n", _md(t3)]
    for head, fig_no in zip(HEADS, (3, 4), strict=True):
        df = ch[head]
        df.to_csv(out / f"fig{fig_no}_{head}_change.csv", index=False)
        files.append(out / f"fig{fig_no}_{head}_change.csv")
        parts += [
            f"\n## Fig. {fig_no}: % change of the {head} SPEED median vs single-task {head} "
            "(positive = better)\n",
            _md(_change_table(df), ".1f"),
        ]
        if not df.empty:
            _plot_changes(df, head, out / f"fig{fig_no}_{head}_change.png")
            files.append(out / f"fig{fig_no}_{head}_change.png")
            parts.append(f"\n![Fig. {fig_no}](fig{fig_no}_{head}_change.png)\n")
    if not cells.empty:
        cols = ["tasks", "weighting", "seed", "status"] + [c for c in SUMMARY_METRICS if c in cells]
        parts += ["\n## All cells (test set)\n", _md(cells[cols])]
    q = _fetch_qualitative(client, cells, out)
    if q:
        files.append(q)
        parts += ["\n## Fig. 5: PHBS-EW on a test image\n", f"![Fig. 5]({q.name})\n"]
    if not cells.empty:
        bad = cells[cells.status != "FINISHED"][["tasks", "weighting", "seed", "status", "error"]]
        parts += ["\n## Failed or unfinished cells\n", _md(bad)]
        timing = cells[["tasks", "weighting", "seed", "status", "wall_s", "reused_from"]].copy()
        parts += [
            "\n## Timing (wall seconds per cell; reused cells cost 0)\n",
            _md(timing, ".1f"),
            f"\nTotal training wall time: {cells.wall_s.sum():.1f} s over "
            f"{int((cells.reused_from == '').sum())} trained cells.\n",
        ]
    (out / "report.md").write_text("\n".join(parts))
    files.insert(0, out / "report.md")
    if log_to_parent:
        for f in files:
            client.log_artifact(parent_id, str(f), "report")
    return Report(cells, t3, ch, files)


@hydra.main(
    config_path=str(Path(__file__).resolve().parents[3] / "conf"), config_name="report", version_base="1.3"
)
def _app(cfg: DictConfig) -> None:
    client = tracking.client_for(cfg.tracking.uri)
    exp = client.get_experiment_by_name(cfg.tracking.experiment_name)
    if exp is None:
        raise SystemExit(f"no experiment {cfg.tracking.experiment_name!r} in {cfg.tracking.uri}")
    parent = cfg.parent_run_id or tracking.latest_parent(client, exp.experiment_id)
    if parent is None:
        raise SystemExit(f"experiment {cfg.tracking.experiment_name!r} has no sweep runs yet")
    sweep_id = client.get_run(parent).data.tags.get("sweep_id", parent)
    out = Path(
        cfg.out_dir or Path(cfg.paths.output_root) / "reports" / cfg.tracking.experiment_name / sweep_id
    )
    rep = build(client, exp.experiment_id, parent, out, log_to_parent=cfg.log_to_parent)
    print((out / "report.md").read_text())
    print(f"report written to {out}")
    del rep


def main() -> None:
    os.environ.setdefault("MTLPOSE_ROOT", str(Path(__file__).resolve().parents[3]))
    _app()
