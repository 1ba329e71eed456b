"""The report's numbers against hand computation, from runs in a real MLflow store."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from mtlpose import runs
from mtlpose.record.store import client_for, experiment_id
from mtlpose.sweep import report
from mtlpose.sweep.report import stats as boot
from tests.helpers.mlflow_runs import cell_tags, child_run, log_per_image
from tests.helpers.stores import empty_store


def _sweep(client, name, seeds=(0,)):
    exp_id = experiment_id(client, name)
    tags = {"kind": runs.SWEEP_KIND, "sweep_id": name, "grid/weighting": "ew,rlw,dwa,gradnorm"}
    parent = client.create_run(exp_id, tags=tags).info.run_id
    for s in seeds:
        child_run(
            client,
            exp_id,
            parent,
            "p",
            "ew",
            s,
            {"test/P/speed_median": 0.20 + 0.01 * s, "test/P/speed_iqr": 0.1},
        )
        child_run(
            client, exp_id, parent, "h", "ew", s, {"test/H/speed_median": 0.10, "test/H/speed_iqr": 0.05}
        )
        child_run(
            client,
            exp_id,
            parent,
            "ph",
            "ew",
            s,
            {"test/P/speed_median": 0.10 + 0.02 * s, "test/H/speed_median": 0.12},
        )
        child_run(
            client,
            exp_id,
            parent,
            "ph",
            "dwa",
            s,
            {"test/P/speed_median": 0.19 + 0.03 * s * (-1) ** s, "test/H/speed_median": 0.09},
        )
    child_run(client, exp_id, parent, "hs", "ew", 0, {}, status="FAILED")
    return exp_id, parent


def test_single_seed_tables_match_hand_computation(tmp_path, store):
    _, client = store
    exp_id, parent = _sweep(client, "one")
    rep = report.build(client, exp_id, parent, tmp_path)
    t3 = rep.table3.set_index("model")
    assert t3.loc["P", "median"] == pytest.approx(0.20) and t3.loc["P", "iqr"] == pytest.approx(0.1)
    assert t3.loc["H", "median"] == pytest.approx(0.10)
    p = rep.changes["P"].set_index(["tasks", "weighting"])
    assert p.loc[("ph", "ew"), "change_pct"] == pytest.approx(50.0)  # 0.2 -> 0.1: 50 % better
    assert p.loc[("ph", "dwa"), "change_pct"] == pytest.approx(5.0)
    h = rep.changes["H"].set_index(["tasks", "weighting"])
    assert h.loc[("ph", "ew"), "change_pct"] == pytest.approx(-20.0)  # worse: negative
    for name in ("report.md", "cells.csv", "table3.csv", "fig3_P_change.png", "fig4_H_change.png"):
        assert (tmp_path / name).stat().st_size > 0
    md = (tmp_path / "report.md").read_text()
    assert "+50.0" in md and "-20.0" in md and "FAILED" in md
    assert "Caveat" not in md  # no median is the failure value


def test_report_flags_medians_that_are_the_failure_value(tmp_path, store):
    """A median of pi + 1 means more than half the images failed: the report says so, per head."""
    _, client = store
    exp_id = experiment_id(client, "fails")
    parent = client.create_run(exp_id, tags={"kind": runs.SWEEP_KIND, "sweep_id": "fails"}).info.run_id
    fail = float(np.pi) + 1
    iqr = {"test/P/speed_iqr": 0.1, "test/H/speed_iqr": 0.0}
    child_run(client, exp_id, parent, "h", "ew", 0, {"test/H/speed_median": fail, **iqr})
    child_run(
        client, exp_id, parent, "ph", "ew", 0, {"test/P/speed_median": 0.3, "test/H/speed_median": fail}
    )
    child_run(client, exp_id, parent, "hb", "ew", 0, {"test/H/speed_median": 0.9})
    child_run(client, exp_id, parent, "p", "ew", 0, {"test/P/speed_median": 0.4, **iqr})
    report.build(client, exp_id, parent, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "in 2 of 3 cells the H median SPEED is the failure value" in md
    assert "the P median" not in md
    logged = {a.path for a in client.list_artifacts(parent, "report")}
    assert "report/report.md" in logged and "report/fig3_P_change.png" in logged


def test_seeds_give_intervals_and_mark_changes_indistinguishable_from_zero(tmp_path, store):
    """Three seeds of every configuration, no per-image scores: the seed spread is the pooled
    within-configuration variance of the log medians, and a change is the difference of the mean
    log medians with a t interval on it (hand computation)."""
    _, client = store
    exp_id, parent = _sweep(client, "seeds", seeds=(0, 1, 2))
    rep = report.build(client, exp_id, parent, tmp_path, log_to_parent=False)
    p = rep.changes["P"].set_index(["tasks", "weighting"])
    base = np.log([0.20, 0.21, 0.22])
    cells = {"ew": np.log([0.10, 0.12, 0.14]), "dwa": np.log([0.19, 0.16, 0.25])}
    groups = [base, *cells.values()]
    var = sum(((g - g.mean()) ** 2).sum() for g in groups) / (2 * len(groups))
    q = stats.t.ppf(0.975, 2 * len(groups))
    for w, sig in (("ew", True), ("dwa", False)):
        d, half = base.mean() - cells[w].mean(), q * np.sqrt(var * 2 / 3)
        row = p.loc[("ph", w)]
        assert row.change_pct == pytest.approx(100 * (1 - np.exp(-d)))
        assert (row.lo, row.hi) == pytest.approx(
            (100 * (1 - np.exp(-(d - half))), 100 * (1 - np.exp(-(d + half))))
        )
        assert row.seeds == 3 and bool(row.significant) is sig
    md = (tmp_path / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| PH |") and "[" in line)
    ew, dwa = row.split("|")[2:4]  # the strategy columns in the grid's order: EW then DWA
    assert ew.strip().endswith("*") and not dwa.strip().endswith("*")
    t3 = rep.table3.set_index("model").loc["P"]
    assert t3.seeds == 3 and t3["median"] == pytest.approx(np.exp(base.mean()))
    assert t3.hi == pytest.approx(np.exp(base.mean() + q * np.sqrt(var / 3)))
    assert isinstance(rep.cells, pd.DataFrame) and len(rep.cells) == 13
    aa = pd.read_csv(tmp_path / "aa.csv")  # seeds 0 and 1 of each configuration, per head
    assert len(aa) == 6 and set(aa.config) == {"P", "H", "PH-EW", "PH-DWA"}


@pytest.mark.slow  # two launches of the mtlpose-report entry point
def test_cli_rebuilds_the_latest_sweep(tmp_path):
    import os
    import subprocess
    import sys

    uri = empty_store(tmp_path / "mlflow.db")
    _sweep(client_for(uri), "cli")
    exe = str(Path(sys.executable).parent / "mtlpose-report")
    out = subprocess.run(
        [exe, f"tracking.uri={uri}", "tracking.experiment_name=cli", f"out_dir={tmp_path / 'rep'}"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ},
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "+50.0" in (tmp_path / "rep" / "report.md").read_text()
    missing = subprocess.run(
        [exe, f"tracking.uri={uri}", "tracking.experiment_name=nope"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert missing.returncode != 0 and "no experiment 'nope'" in missing.stderr


def test_one_seed_intervals_are_bootstraps_over_the_logged_test_images(tmp_path, store):
    """Table 3 and the % changes get their intervals from the per-image CSVs: the baseline's median
    interval from the bootstrap variance of its log, and a paired interval that is exactly 0 for an
    identical cell and exactly the scale for a uniformly scaled one; the label prior beside them."""
    _, client = store
    exp_id = experiment_id(client, "boot")
    parent = client.create_run(exp_id, tags={"kind": runs.SWEEP_KIND, "sweep_id": "boot"}).info.run_id
    rng = np.random.default_rng(0)
    h = rng.exponential(0.3, size=120)
    ref = {"prior/speed_median": 1.0}

    def cell(tasks, w, scores):
        m = {"test/H/speed_median": float(np.median(scores)), "test/H/speed_iqr": 0.1, **ref}
        child_run(client, exp_id, parent, tasks, w, 0, m, per_image={"H/speed": scores})

    cell("h", "ew", h)
    cell("hb", "ew", h.copy())
    cell("hs", "ew", 0.8 * h)
    rep = report.build(client, exp_id, parent, tmp_path, log_to_parent=False)
    t3 = rep.table3.set_index("model").loc["H"]
    # no configuration has several seeds: the interval is the test images' alone (normal quantile)
    half = stats.norm.ppf(0.975) * np.sqrt(boot.log_median_var(h))
    expect = boot.Interval(np.median(h), np.median(h) * np.exp(-half), np.median(h) * np.exp(half))
    assert (t3["median"], t3.lo, t3.hi) == pytest.approx(tuple(expect))
    assert t3.prior == pytest.approx(1.0)
    ch = rep.changes["H"].set_index("tasks")
    assert (ch.loc["hb", "lo"], ch.loc["hb", "hi"]) == (0.0, 0.0) and not ch.loc["hb", "significant"]
    assert ch.loc["hs", "change_pct"] == pytest.approx(20.0) and ch.loc["hs", "lo"] == pytest.approx(20.0)
    assert ch.loc["hs", "significant"]
    md = (tmp_path / "report.md").read_text()
    assert f"{expect.estimate:.3f} [{expect.lo:.3f}, {expect.hi:.3f}]" in md
    assert "+20.0 [+20.0, +20.0] *" in md and "label prior" in md
    assert "Against the floor" in md and "0.80x the prior" not in md  # the worst cell is h itself


def test_test_domains_are_reported_side_by_side(tmp_path, store):
    """A SPEED+ sweep (``test/<domain>/<code>/...``, one per-image CSV with a domain column): every
    table and figure compares each domain's H on its own images, against that domain's prior."""
    _, client = store
    exp_id = experiment_id(client, "domains")
    parent = client.create_run(exp_id, tags={"kind": runs.SWEEP_KIND, "sweep_id": "d"}).info.run_id
    rng = np.random.default_rng(1)
    light, sun = rng.exponential(0.2, size=60), rng.exponential(0.6, size=40)  # the domain gap

    def cell(tasks, scale):
        tags = cell_tags(parent, tasks, "ew", 0, domains=("lightbox", "sunlamp"))
        run = client.create_run(exp_id, tags=tags).info.run_id
        scores = {"lightbox": light * scale, "sunlamp": sun * scale}
        for d, v in scores.items():
            client.log_metric(run, f"test/{d}/H/speed_median", float(np.median(v)))
            client.log_metric(run, f"test/{d}/H/speed_iqr", 0.1)
        client.log_metric(run, "prior/lightbox/speed_median", 1.0)
        client.log_metric(run, "prior/sunlamp/speed_median", 2.0)
        log_per_image(client, run, {runs.test_split(d): {"H/speed": v} for d, v in scores.items()})
        client.set_terminated(run, "FINISHED")

    cell("h", 1.0)
    cell("hb", 0.5)
    rep = report.build(client, exp_id, parent, tmp_path, log_to_parent=False)
    t3 = rep.table3.set_index("model")
    assert list(t3.index) == ["lightbox/H", "sunlamp/H"]
    z = stats.norm.ppf(0.975)  # one seed each: the domain's test images alone
    assert (t3.loc["lightbox/H", "median"], t3.loc["lightbox/H", "lo"]) == pytest.approx(
        (np.median(light), np.median(light) * np.exp(-z * np.sqrt(boot.log_median_var(light))))
    )
    assert t3.loc["sunlamp/H", "hi"] == pytest.approx(
        np.median(sun) * np.exp(z * np.sqrt(boot.log_median_var(sun)))
    )
    assert t3.loc["lightbox/H", "prior"] == 1.0 and t3.loc["sunlamp/H", "prior"] == 2.0
    for head in ("lightbox/H", "sunlamp/H"):  # halved scores: +50 %, paired on that domain's images
        ch = rep.changes[head].set_index("tasks").loc["hb"]
        assert (ch.change_pct, ch.lo, ch.hi) == pytest.approx((50.0, 50.0, 50.0))
    assert (tmp_path / "fig3_lightbox-H_change.png").is_file() and (
        tmp_path / "fig4_sunlamp-H_change.png"
    ).is_file()
    md = (tmp_path / "report.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| tasks") and "lightbox/H" in line)
    cols = [c.strip() for c in header.strip("|").split("|")]
    assert cols.index("sunlamp/H") > cols.index("lightbox/H")
    assert "lightbox/H / prior" in cols and "sunlamp/H / prior" in cols
