"""The sweep report, built from MLflow (never from process memory): the paper's Table 3, Fig. 3-5.

Reads the children of one sweep's parent run, so it works the same for every launcher, for a
relaunched (partly reused) sweep and for a grid narrowed on the command line. Writes Markdown, HTML,
CSV and PNG files to disk and logs them to the parent run.

Which heads are compared comes from the runs themselves: each run's ``task_meta`` tag (written from
the task objects, :func:`mtlpose.sweep.tracking.task_meta`) says which of its tasks produce a pose
and each task's headline metric; the strategies keep the order of the sweep's grid (the parent's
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
* Intervals (:mod:`mtlpose.sweep.stats`): one seed, bootstrap over the test images (paired for the
  changes), from each run's per-image CSV; several seeds, t-intervals across seeds.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from mtlpose.paths import CONF
from mtlpose.sweep import tracking
from mtlpose.sweep.claims import PAPER_TABLE3, RULES, claims_table
from mtlpose.sweep.estimates import Estimates, aa_pairs, grid_cells, power_checks

log = logging.getLogger(__name__)

nan = float("nan")

QUALITATIVE_DIR = "figures"


def task_meta(cells: pd.DataFrame) -> dict[str, dict]:
    """{code: {pose, headline, higher_is_better}} over every cell. Order: the tasks of the cell with
    the most pose heads (then the most tasks) first, in its configuration's order (PHBS: P, H)."""
    metas = [json.loads(t or "{}") for t in cells.get("task_meta", pd.Series(dtype=str)).dropna()]
    metas.sort(key=lambda m: (-sum(v.get("pose", False) for v in m.values()), -len(m)))
    meta: dict[str, dict] = {}
    for m in metas:
        for code, v in m.items():
            meta.setdefault(code, v)
    return meta


def domains_of(cells: pd.DataFrame) -> list[str]:
    """The named test domains of the sweep's runs (SPEED+: lightbox, sunlamp), [] for one test set."""
    tags = cells.get("test_domains", pd.Series(dtype=str)).dropna()
    return next((tracking.split_domains(t) for t in tags if t), [])


def pose_heads(cells: pd.DataFrame) -> list[str]:
    """The pose outputs compared: the codes of the tasks that produce a pose (the paper's grid: P,
    H), or with test domains each code's ``<domain>/<code>``, domains side by side."""
    return tracking.pose_outputs(task_meta(cells), domains_of(cells))


# SPEED of a failed image (rotation error pi, zero translation: relative error 1); a median equal to
# it means more than half of the test images failed.
FAILURE_SPEED = float(np.pi) + 1.0


def failure_medians(cells: pd.DataFrame) -> dict[str, tuple[int, int]]:
    """{head: (cells whose median SPEED is the failure value, cells with that head)}, heads with any."""
    out = {}
    for head in pose_heads(cells):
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
    changes: dict[
        str, pd.DataFrame
    ]  # head -> rows (tasks, weighting): change_pct, lo, hi, seeds, significant
    files: list[Path]
    profile: dict[str, str]


def cells_frame(client, exp_id: str, parent_id: str) -> pd.DataFrame:
    """One row per child run: tags, status, duration, the final test metrics and the references
    (``prior/*``, ``untrained/*``), the last epoch's mean weights and the steps trained."""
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
                "task_meta": t.get("task_meta", "{}"),
                "test_domains": t.get("test_domains", ""),
                "stop_after": t.get("stop_after", ""),
                "wall_s": 0.0 if t.get("reused_from") else (end - r.info.start_time) / 1000.0,
                **{
                    k: v
                    for k, v in m.items()
                    if k.startswith(("test/", "prior/", "untrained/", "train/steps"))
                    or (k.startswith("weight/") and k.endswith(("_epoch", "acting_share")))
                },
            }
        )
    df = pd.DataFrame(rows)
    if not df.empty:
        df = df.sort_values(["tasks", "weighting", "seed"]).reset_index(drop=True)
    return df


PER_IMAGE_ARTIFACT = "eval/test_per_image.csv"


def per_image_scores(client, cells: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """{run_id: per-image test CSV} of every FINISHED cell (a reused cell reads the run that trained)."""
    from mtlpose.training.module import read_rows  # the CSV's writer (imports torch: not at start-up)

    out = {}
    if cells.empty:
        return out
    os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] = "false"  # one bar per file otherwise
    with tempfile.TemporaryDirectory() as tmp:
        for row in cells[cells.status == "FINISHED"].itertuples():
            source = row.reused_from or row.run_id
            try:
                path = client.download_artifacts(source, PER_IMAGE_ARTIFACT, str(Path(tmp) / source))
            except Exception as e:  # noqa: BLE001 - a cell without the CSV gets no interval, not a crash
                log.warning("no per-image scores for run %s: %s", source, e)
                continue
            out[row.run_id] = read_rows(path)
    return out


def profile_of(client, cells: pd.DataFrame) -> dict[str, str]:
    """What the sweep trained, from the params of its first trained cell (the header of the report)."""
    if cells.empty:
        return {}
    done = cells[cells.status == "FINISHED"]
    if done.empty:
        return {}
    row = done.iloc[0]
    run = client.get_run(row.reused_from or row.run_id)
    params = run.data.params
    steps = run.data.metrics.get("train/steps")
    out = {
        "profile": run.data.tags.get("profile", "?"),
        "data": (
            f"{params['data/poses']}; {params.get('data/images', '?')} in " if "data/poses" in params else ""
        )
        + params.get("data_root", "?"),
        "input": f"{params.get('image_size', '?')} px",
        "backbone": f"{params.get('backbone', '?')}, weights {params.get('backbone_weights', '?')}, "
        f"{params.get('freeze', '0')} leading stages frozen (the stem counts as one)",
        "training": f"{params.get('epochs', '?')} epochs, "
        + (f"{int(steps)} steps, " if steps is not None else "")
        + f"batch {params.get('batch_size', '?')}, lr {params.get('lr', '?')}",
    }
    if run.data.tags.get("profile_note"):
        out["cannot show"] = run.data.tags["profile_note"]
    return out


def table3(estimates: dict[str, Estimates], cells: pd.DataFrame) -> pd.DataFrame:
    """Each single-task pose head: median SPEED (the geometric mean over its seeds) with its interval
    (seeds and test images), IQR, failures, the references and the paper's Table 3 beside it."""
    rows = []
    grid = grid_cells(cells)
    for head, est in estimates.items():
        key = est.baseline()
        if key is None:
            continue
        ci = est.interval(key)
        base = grid[grid.single_task & (grid.tasks == key[0])]
        base = base[base[f"test/{head}/speed_median"].notna()].drop_duplicates("seed")
        paper = PAPER_TABLE3.get(head.rpartition("/")[2], (nan, nan))
        rows.append(
            {
                "model": head,
                "median": ci.estimate,
                "lo": ci.lo,
                "hi": ci.hi,
                "iqr": float(base[f"test/{head}/speed_iqr"].mean()),
                "failures": float(base.get(f"test/{head}/failures", pd.Series([nan])).mean()),
                "prior": float(base[pk].mean()) if (pk := tracking.prior_key(head)) in base else nan,
                "untrained": float(base[f"untrained/{head}/speed_median"].mean())
                if f"untrained/{head}/speed_median" in base
                else nan,
                "seeds": len(base),
                "paper_median": paper[0],
                "paper_iqr": paper[1],
            }
        )
    return pd.DataFrame(rows)


def changes(est: Estimates) -> pd.DataFrame:
    """% change of the head's SPEED median vs its single-task baseline, per (tasks, weighting), with
    the interval of :meth:`Estimates.change` (seeds and the paired test images). ``significant``: the
    interval excludes 0. Also the configuration's median and its interval."""
    base = est.baseline()
    rows = []
    if base is None:
        return pd.DataFrame(rows)
    for key, c in est.configs[~est.configs.single_task.astype(bool)].iterrows():
        ci, med = est.change(key, base), est.interval(key)
        rows.append(
            {
                "tasks": key[0],
                "weighting": key[1],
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


def strategy_order(grid: list[str]):
    """Sort key: the strategies in the grid's order, others alphabetically after them."""

    def key(name: str) -> tuple[int, str]:
        return (grid.index(name) if name in grid else len(grid), name)

    return key


def _plot_changes(df: pd.DataFrame, head: str, path: Path, base: float, prior: float, order) -> None:
    """Top: % change with its interval (hatched: the interval contains 0). Bottom: each cell's median
    SPEED with its interval against the single-task baseline and the label prior."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = sorted(df.tasks.unique(), key=lambda s: (-len(s), s))
    strategies = sorted(df.weighting.unique(), key=order)
    width = 0.8 / max(len(strategies), 1)
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(max(5.0, 1.5 + 0.9 * len(configs)), 6.4), sharex=True, height_ratios=(3, 2)
    )
    x0 = np.arange(len(configs))
    for i, w in enumerate(strategies):
        sub = df[df.weighting == w].set_index("tasks").reindex(configs)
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
    ax.axhline(0, color="k", lw=0.8)
    ax.set_ylabel(f"% change of {head} SPEED median\n(positive = better)")
    # two lines: a grid of one or two configurations gives a narrow figure
    ax.set_title(f"{head}: change vs single-task {head}\n(95 % intervals; hatched: contains 0)")
    ax.legend(fontsize=8, ncols=min(len(strategies), 4))
    ax2.axhline(base, color="k", lw=1.0, label=f"single-task {head} {base:.3f}")
    if prior == prior:
        ax2.axhline(prior, color="tab:red", lw=1.0, ls="--", label=f"label prior {prior:.3f}")
    ax2.set_ylim(
        0, max(prior if prior == prior else 0, float(np.nanmax(df.median_hi.fillna(df["median"])))) * 1.1
    )
    ax2.set_ylabel(f"{head} SPEED median")
    ax2.legend(fontsize=8, loc="lower right")
    ax2.set_xticks(x0, [c.upper() for c in configs])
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


def _with_interval(v: float, lo: float, hi: float, fmt: str = ".3f") -> str:
    if v != v:
        return ""
    return format(v, fmt) + (f" [{lo:{fmt}}, {hi:{fmt}}]" if lo == lo and hi == hi else "")


def _change_table(df: pd.DataFrame, order) -> pd.DataFrame:
    """Pivot: configurations x strategies, '+12.3 [+5.1, +19.0] *' (* = the interval excludes 0)."""
    if df.empty:
        return df

    def fmt(r):
        return _with_interval(r.change_pct, r.lo, r.hi, "+.1f") + (" *" if r.significant else "")

    out = df.assign(cell=df.apply(fmt, axis=1)).pivot(index="tasks", columns="weighting", values="cell")
    out = out.reindex(sorted(out.index, key=lambda s: (-len(s), s)))
    out = out[sorted(out.columns, key=order)]
    out.index = [i.upper() for i in out.index]
    return out.reset_index(names="config").fillna("")


def _table3_md(t3: pd.DataFrame) -> pd.DataFrame:
    if t3.empty:
        return t3
    return pd.DataFrame(
        {
            "model": t3.model,
            "median [95 % CI]": [_with_interval(r.median, r.lo, r.hi) for r in t3.itertuples()],
            "IQR": t3.iqr.map("{:.3f}".format),
            "failures": t3.failures.map(lambda v: "" if v != v else f"{v:.0f}"),
            "label prior": t3.prior.map(lambda v: "" if v != v else f"{v:.3f}"),
            "/ prior": (t3["median"] / t3.prior).map(lambda v: "" if v != v else f"{v:.2f}"),
            "untrained": t3.untrained.map(lambda v: "" if v != v else f"{v:.3f}"),
            "seeds": t3.seeds,
            "paper median": t3.paper_median.map(lambda v: "" if v != v else f"{v:.3f}"),
            "paper IQR": t3.paper_iqr.map(lambda v: "" if v != v else f"{v:.3f}"),
        }
    )


def _cells_md(cells: pd.DataFrame, estimates: dict[str, Estimates]) -> pd.DataFrame:
    """Every cell: status, each pose head's median [CI] (a one-seed interval: seeds and test images),
    / label prior and failures, the other tasks' headline metrics, the last epoch's mean weights and
    the share of steps at which the strategy acted."""
    meta = task_meta(cells)
    heads = pose_heads(cells)
    domains = domains_of(cells)
    rows = []
    for r in cells.itertuples():
        # a single-task cell is the same under every strategy: it trained under whichever came first
        weighting = "(any)" if r.single_task else r.weighting
        check = f" (stopped at {r.stop_after})" if str(r.stop_after or "") else ""
        row = {"tasks": r.tasks + check, "weighting": weighting, "seed": r.seed, "status": r.status}
        for head in heads:
            pk = tracking.prior_key(head)
            prior = cells.at[r.Index, pk] if pk in cells else nan
            col = f"test/{head}/speed_median"
            v = cells.at[r.Index, col] if col in cells else nan
            ci = estimates[head].run_interval(r.run_id, v) if v == v and head in estimates else (v, nan, nan)
            row[head] = _with_interval(float(v), ci[1], ci[2]) if v == v else ""
            row[f"{head} / prior"] = f"{v / prior:.2f}" if v == v and prior == prior else ""
            fail = cells.at[r.Index, f"test/{head}/failures"] if f"test/{head}/failures" in cells else nan
            row[f"{head} failures"] = "" if fail != fail else f"{fail:.0f}"
        for code, m in meta.items():
            if m.get("pose"):
                continue
            for name in tracking.outputs([code], domains):
                col = f"test/{name}/{m['headline']}"
                if col in cells:
                    v = cells.at[r.Index, col]
                    row[f"{name} {m['headline']}"] = "" if v != v else f"{v:.3f}"
        weights = [
            f"{code} {cells.at[r.Index, f'weight/{code}_epoch']:.2f}"
            for code in r.tasks.upper()
            if f"weight/{code}_epoch" in cells
            and cells.at[r.Index, f"weight/{code}_epoch"] == cells.at[r.Index, f"weight/{code}_epoch"]
        ]
        row["weights (last epoch)"] = " ".join(weights) if len(weights) > 1 else ""
        acting = cells.at[r.Index, "weight/acting_share"] if "weight/acting_share" in cells else nan
        row["acting"] = "" if acting != acting or r.single_task else f"{acting:.0%}"
        rows.append(row)
    return pd.DataFrame(rows)


def _signal(cells: pd.DataFrame) -> list[str]:
    """One line per head: do the cells beat the label prior (the image ignored)?"""
    lines = []
    if cells.empty:
        return lines
    ok = grid_cells(cells)
    for head in pose_heads(cells):
        col, pk = f"test/{head}/speed_median", tracking.prior_key(head)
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
    return lines


def qualitative_cell(cells: pd.DataFrame, order) -> pd.Series | None:
    """The finished cell with the most tasks under the first strategy of the grid (PHBS-EW)."""
    done = grid_cells(cells)
    if done.empty:
        return None
    key = done.apply(lambda r: (-len(r.tasks), order(r.weighting), r.tasks, r.seed), axis=1)
    return done.loc[key.sort_values().index[0]]


def _fetch_qualitative(client, cells: pd.DataFrame, out: Path, order) -> Path | None:
    row = qualitative_cell(cells, order)
    if row is None:
        return None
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
        dest = out / f"qualitative_{row.tasks}_{row.weighting}.png"
        dest.write_bytes(local.read_bytes())
    return dest


def build(client, exp_id: str, parent_id: str, out_dir: Path, log_to_parent: bool = True) -> Report:
    """Build every table and figure of one sweep into ``out_dir`` (and onto the parent run)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cells = cells_frame(client, exp_id, parent_id)
    images = per_image_scores(client, cells)
    profile = profile_of(client, cells)
    grid = client.get_run(parent_id).data.tags.get("grid/weighting", "")
    order = strategy_order([w for w in grid.split(",") if w])
    heads = pose_heads(cells)
    est = {head: Estimates.of(cells, images, head) for head in heads}
    t3 = table3(est, cells)
    ch = {head: changes(est[head]) for head in heads}
    checks = {"aa": aa_pairs(cells, images, heads), "power": power_checks(cells, images, heads)}
    claims = _claims(est, domains_of(cells))
    files = _write_csv(out, cells=cells, table3=t3, aa=checks["aa"], power=checks["power"], claims=claims)
    parts = ["# Sweep report\n", f"Parent run `{parent_id}`; {len(cells)} cells.\n"]
    if profile:
        parts += ["## What was trained\n", "\n".join(f"- **{k}**: {v}" for k, v in profile.items()) + "\n"]
    parts += _claims_md(claims)
    signal = _signal(cells)
    if signal:
        parts += ["## Against the floor\n", "\n".join(signal) + "\n"]
    for head, (n, total) in failure_medians(cells).items():
        parts.append(
            f"> **Caveat:** in {n} of {total} cells the {head} median SPEED is the failure value "
            f"π + 1 = {FAILURE_SPEED:.4f}: more than half of their test images are failures (no pose), "
            f"so {head}'s medians and its % changes there say nothing about the methods.\n"
        )
    parts += _intervals_md(est, checks, max((len(v) for v in images.values()), default=0))
    parts += ["## Table 3: single-task SPEED score (test set)\n", _md(_table3_md(t3))]
    parts += _figures_md(out, ch, t3, order, files)
    parts += _strategies_md(cells, order)
    if not cells.empty:
        parts += ["\n## All cells (test median SPEED [95 % CI])\n", _md(_cells_md(cells, est))]
    q = _fetch_qualitative(client, cells, out, order)
    if q:
        files.append(q)
        cell = q.stem.removeprefix("qualitative_").replace("_", "-", 1).upper()
        parts += [f"\n## Qualitative: {cell} on a test image\n", f"![{cell}]({q.name})\n"]
    parts += _status_md(cells)
    (out / "report.md").write_text("\n".join(parts))
    write_html(out / "report.md", out / "report.html")
    files[:0] = [out / "report.md", out / "report.html"]
    if log_to_parent:
        for f in files:
            client.log_artifact(parent_id, str(f), "report")
        _log_bounds(client, cells, est)
    return Report(cells, t3, ch, files, profile)


def _write_csv(out: Path, **frames: pd.DataFrame) -> list[Path]:
    files = []
    for name, df in frames.items():
        df.to_csv(out / f"{name}.csv", index=False)
        files.append(out / f"{name}.csv")
    return files


def _claims(est: dict[str, Estimates], domains: list[str]) -> pd.DataFrame:
    """The claims table of the P and H outputs (with test domains: one block per domain)."""
    blocks = []
    for domain in domains or [""]:
        prefix = f"{domain}/" if domain else ""
        mine = {code: est[prefix + code] for code in ("P", "H") if prefix + code in est}
        if mine:
            df = claims_table(mine)
            if domain:
                df.insert(0, "domain", domain)
            blocks.append(df)
    return pd.concat(blocks, ignore_index=True) if blocks else pd.DataFrame()


def _claims_md(claims: pd.DataFrame) -> list[str]:
    if claims.empty:
        return []
    view = claims.assign(effect=[_with_interval(r.effect, r.lo, r.hi, "+.1f") for r in claims.itertuples()])
    view = view.drop(columns=["lo", "hi"])
    counts = claims.verdict.value_counts()
    rules = "; ".join(f"**{k}**: {v}" for k, v in RULES.items())
    return [
        "## The paper's claims: what this grid says\n",
        f"{counts.get('reproduced', 0)} reproduced, {counts.get('contradicted', 0)} contradicted, "
        f"{counts.get('inconclusive', 0)} inconclusive (`claims.csv`). Effect: % change of the median SPEED, "
        "positive = the configuration the claim names scores lower (better), with its 95 % interval "
        "(seeds and test images, see *Intervals*). Rules: " + rules + ".\n",
        _md(view),
    ]


def _intervals_md(est: dict[str, Estimates], checks: dict[str, pd.DataFrame], n_test: int) -> list[str]:
    """How the intervals are made, the seed spread per head, and their check: A/A pairs and power."""
    lines = []
    for head, e in est.items():
        n = int((e.configs.n > 1).sum()) if not e.configs.empty else 0
        sd = float(np.sqrt(e.spread.var))
        lines.append(
            f"- {head}: seed spread σ = {sd:.3f} on the log median SPEED (a factor ×{np.exp(sd):.3f}), "
            f"from {n} configurations with several seeds ({e.spread.df} degrees of freedom; "
            f"t quantile {e.q:.2f})"
        )
    aa, power = checks["aa"], checks["power"]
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
    if not aa.empty:
        parts += [
            f"\n**A/A check** (`aa.csv`): two seeds of one configuration, scored as any comparison with "
            f"the seed spread of the *other* configurations: {int(aa.declared.sum())} of {len(aa)} declared "
            "different (expected about 1 in 20).\n",
            _md(aa.drop(columns=["spread_df"]), ".1f"),
        ]
    if not power.empty:
        parts += [
            f"\n**Power** (`power.csv`): the same network stopped early against the finished one, a loss "
            f"known to be real: {int(power.declared.sum())} of {len(power)} declared.\n",
            _md(power.drop(columns=["spread_df"]), ".1f"),
        ]
    return parts


def _figures_md(
    out: Path, ch: dict[str, pd.DataFrame], t3: pd.DataFrame, order, files: list[Path]
) -> list[str]:
    parts = []
    t3i = t3.set_index("model") if not t3.empty else t3
    for fig_no, (head, df) in enumerate(ch.items(), start=3):
        stem = f"fig{fig_no}_{head.replace('/', '-')}_change"  # lightbox/H -> lightbox-H
        df.to_csv(out / f"{stem}.csv", index=False)
        files.append(out / f"{stem}.csv")
        parts += [
            f"\n## Fig. {fig_no}: % change of the {head} SPEED median vs single-task {head} "
            "(positive = better)\n",
            "95 % intervals: seeds and the paired test images (see *Intervals*); `*`: the interval "
            "excludes 0.\n",
            _md(_change_table(df, order), ".1f"),
        ]
        if not df.empty and head in t3i.index:
            base, prior = t3i.loc[head, "median"], t3i.loc[head, "prior"]
            _plot_changes(df, head, out / f"{stem}.png", base, prior, order)
            files.append(out / f"{stem}.png")
            parts.append(f"\n![Fig. {fig_no}]({stem}.png)\n")
    return parts


def _strategies_md(cells: pd.DataFrame, order) -> list[str]:
    """How often each strategy acted: the share of its training steps whose weights were not uniform."""
    col = "weight/acting_share"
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
        "by more than 1 % (`weight/acting_share`; every step's weights are logged as `weight/<code>`).\n",
        _md(df),
    ]


def _status_md(cells: pd.DataFrame) -> list[str]:
    if cells.empty:
        return []
    bad = cells[cells.status != "FINISHED"][["tasks", "weighting", "seed", "status", "error"]]
    timing = cells[["tasks", "weighting", "seed", "status", "wall_s", "reused_from"]].copy()
    return [
        "\n## Failed or unfinished cells\n",
        _md(bad),
        "\n## Timing (wall seconds per cell; reused cells cost 0)\n",
        _md(timing, ".1f"),
        f"\nTotal training wall time: {cells.wall_s.sum():.1f} s over "
        f"{int((cells.reused_from == '').sum())} trained cells.\n",
    ]


def _log_bounds(client, cells: pd.DataFrame, est: dict[str, Estimates]) -> None:
    """Each cell's interval as metrics beside its median (``test/<head>/speed_median_lo``, ``_hi``,
    3 digits), for the MLflow runs table; a store that refuses is logged, not raised."""
    for r in cells[cells.status == "FINISHED"].itertuples():
        for head, e in est.items():
            v = (
                cells.at[r.Index, f"test/{head}/speed_median"]
                if f"test/{head}/speed_median" in cells
                else nan
            )
            if v != v:
                continue
            ci = e.run_interval(r.run_id, float(v))
            try:
                client.log_metric(r.run_id, f"test/{head}/speed_median_lo", round(ci.lo, 3))
                client.log_metric(r.run_id, f"test/{head}/speed_median_hi", round(ci.hi, 3))
            except Exception as ex:  # noqa: BLE001
                log.warning("could not log the interval of run %s: %s", r.run_id, ex)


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


@hydra.main(config_path=str(CONF), config_name="report", version_base="1.3")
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
    _app()
