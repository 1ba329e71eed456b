"""The sweep end to end: Hydra multirun -> MLflow parent + children -> report; relaunch; failures."""

import itertools
import json
import os
import subprocess
import warnings
from pathlib import Path

import pandas as pd
import pytest

from mtlpose import runs
from mtlpose.record import tracking
from mtlpose.record.store import client_for, experiment_id
from tests.helpers.stores import empty_store
from tests.helpers.sweeps import TINY, TRAIN, launch, runs_by_name, sweep_runs

REPO = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.integration, pytest.mark.slow]


# The grid every test of a finished sweep reads (one launch, on a real server, under the quick grid's
# own launcher, local_parallel): single-task cells listed under two strategies, the extra cells of the
# quick grid that match it (a second seed of P, H and PH-EW; PH-EW stopped after a third and after two
# thirds of the schedule), 3 epochs so that each check cell stops early.
GRID = ["tasks=p,h,ph,hb", "weighting=ew,dwa", "trainer.max_epochs=3"]
CELLS = ["h-s0", "h-s1", "hb-dwa-s0", "hb-ew-s0", "p-s0", "p-s1", "ph-dwa-s0", "ph-ew-s0"]
CELLS = sorted([*CELLS, "ph-ew-s0-stop34", "ph-ew-s0-stop67", "ph-ew-s1"])


def test_grid_on_a_real_server_relaunch_and_failure(mlflow_server, toy, tmp_path):
    """One grid end to end on a real ``mlflow server``: the console, the cells' tags and metrics, the
    extra cells and what the report makes of them, the printed URL in a real browser; a relaunch
    reuses every cell; a failing cell is recorded FAILED and the others finish."""
    client = client_for(mlflow_server)
    with_extra = [o for o in TINY if not o.startswith("hydra.sweeper.extra")]
    # two listed GPUs, which the two workers of local_parallel share out (on a CPU: trained on the CPU)
    gpus = {"CUDA_VISIBLE_DEVICES": "5,7"}
    log = launch(
        tmp_path / "s1", mlflow_server, *GRID, f"data.root={toy['masks']}", extra=with_extra, env=gpus
    )
    parent, kids = runs_by_name(client, "s1")
    _check_gpu_slots(tmp_path / "s1")
    _check_console_and_cells(client, log, tmp_path / "s1", parent, kids)
    _check_extra_cells(kids, tmp_path / "s1" / "report")
    _check_report(client, tmp_path / "s1" / "report", parent, kids)
    _check_in_a_browser(client, log, parent, kids, tmp_path)

    # relaunching the same grid trains nothing: every cell is recorded as reused (a single-task cell
    # under whichever strategy claimed it first: the same cell, by its config hash)
    log = launch(tmp_path / "s2", mlflow_server, *GRID, f"data.root={toy['masks']}", extra=with_extra)
    _, again = runs_by_name(client, "s2")
    first = {r.data.tags["config_hash"]: r for r in kids.values()}
    assert len(again) == len(kids) and {r.data.tags["config_hash"] for r in again.values()} == set(first)
    for r in again.values():
        orig = first[r.data.tags["config_hash"]]
        assert r.info.status == "FINISHED" and r.data.tags["reused_from"] == orig.info.run_id
        for key in ("test/H/speed_median", "test/P/speed_median"):
            assert r.data.metrics.get(key) == orig.data.metrics.get(key)
    assert "Epoch 0" not in log and "reused" in log

    # a cell that fails (S on a dataset without masks) is recorded FAILED; the others finish
    log = launch(
        tmp_path / "s3",
        mlflow_server,
        "tasks=h,ph,hb,hs",
        "weighting=ew",
        f"data.root={toy['nomasks']}",
        rc=1,
    )
    assert "4 cells, 1 failed (3 trained, 1 failed)" in log and "1 FAILED cell: exit status 1" in log
    _, mixed = sweep_runs(client, "s3")
    assert {n: r.info.status for n, r in mixed.items()} == {
        "h-ew": "FINISHED",
        "ph-ew": "FINISHED",
        "hb-ew": "FINISHED",
        "hs-ew": "FAILED",
    }
    assert "mask" in mixed["hs-ew"].data.tags["error"]
    report_dir = tmp_path / "s3" / "report"
    md = (report_dir / "report.md").read_text()
    assert "hs" in md.split("## Failed or unfinished cells")[1].split("##")[0]
    base = mixed["h-ew"].data.metrics["test/H/speed_median"]
    fig4 = pd.read_csv(report_dir / "fig4_H_change.csv").set_index("tasks")
    for name in ("ph", "hb"):
        expect = 100 * (base - mixed[f"{name}-ew"].data.metrics["test/H/speed_median"]) / base
        assert fig4.loc[name, "change_pct"] == pytest.approx(expect)
    assert (report_dir / "fig4_H_change.png").stat().st_size > 0
    html = (report_dir / "report.html").read_text()  # one page: the figure inlined
    assert "data:image/png;base64," in html and 'src="fig4_H_change.png"' not in html


def _check_console_and_cells(client, log, sweep_dir, parent, kids):
    """A header, one line per cell with its score and interval, a summary; no chatter. Each cell
    FINISHED with its tags and SPEED metrics; a single-task cell listed under two strategies trained
    once, though the launcher starts cells side by side (the cells claim their config)."""
    assert "13 jobs" in log and client.tracking_uri in log and "sweep done in" in log
    assert "0 failed" in log and "report.md" in log
    for name in CELLS:
        line = next(x for x in log.splitlines() if f"/13] {kids[name].info.run_name} " in x)
        if "h" in name.split("-")[0]:
            assert f"H {kids[name].data.metrics['test/H/speed_median']:.3f} [" in line, line
    assert "/runs?viewStateShareKey=s1" in log and "mlflow ui" not in log  # a server: its own URL
    for chatter in ("GPU available", "Tip:", "LeafSpec", "limit_val_batches", "A worker stopped", "srun"):
        assert chatter not in log, chatter
    job_log = next(sweep_dir.glob("*-ph-ew-s0/train.log")).read_text()
    assert "GPU available" in job_log  # kept in the cell's own log
    assert parent.info.status == "FINISHED" and parent.data.tags["grid"] == "quick"
    assert sorted(kids) == CELLS  # p-dwa and h-dwa: the same cells as p-ew and h-ew, not trained again
    for name, r in kids.items():
        assert r.info.status == "FINISHED", (name, r.data.tags.get("error"))
        assert {"tasks", "weighting", "seed", "profile", "git_sha", "config_hash"} <= set(r.data.tags)
        assert r.data.tags["profile"] == "quick" and f"-s{r.data.tags['seed']}" in name
        heads = name.split("-")[0].upper()
        for code in "PH":
            for key in ("speed_median", "speed_iqr"):
                assert (f"test/{code}/{key}" in r.data.metrics) == (code in heads), (name, code, key)


def _check_gpu_slots(sweep_dir):
    """Each job saw one GPU of its worker's slot, and the two workers saw different ones."""
    import re

    seen = []
    for log in sweep_dir.glob("*/train.log"):
        slots = re.findall(r"trains on GPU (\d+) \(CUDA_VISIBLE_DEVICES\)", log.read_text())
        assert len(slots) == 1, (log, slots)
        seen += slots
    assert len(seen) >= len(CELLS) and set(seen) == {"5", "7"}, seen  # a job per folder


def _check_extra_cells(kids, report_dir):
    """The quick grid's extra cells: a second seed, PH-EW stopped after a third and two thirds; the
    report's A/A pairs, power check and claims come from them, and every cell carries its interval's
    bounds for the MLflow view."""
    for name, share, steps in (("ph-ew-s0-stop34", "0.34", 2), ("ph-ew-s0-stop67", "0.67", 4)):
        early = kids[name]  # 1 and 2 of 3 epochs, 2 steps each
        assert early.data.tags["stop_after"] == share and early.data.metrics["train/steps"] == steps
    full = kids["ph-ew-s0"]
    assert full.data.metrics["train/steps"] == 6 and "weight/acting_share" in full.data.metrics
    assert {"test/P/speed_median_lo", "test/P/speed_median_hi", "test/H/speed_median_lo"} <= set(
        full.data.metrics
    )
    aa = pd.read_csv(report_dir / "aa.csv")
    assert sorted(zip(aa.config, aa["head"], strict=True)) == [
        ("H", "H"),
        ("P", "P"),
        ("PH-EW", "H"),
        ("PH-EW", "P"),
    ]
    power = pd.read_csv(report_dir / "power.csv")
    assert sorted(power["head"]) == ["H", "H", "P", "P"]  # each check cell against the full PH-EW
    claims = pd.read_csv(report_dir / "claims.csv")
    assert claims.loc[claims.claim == "H helps P", "evidence"].iloc[0].startswith("P; PH vs P")
    md = (report_dir / "report.md").read_text()
    assert "A/A check" in md and "Power" in md and "The paper's claims" in md


def _check_report(client, report_dir, parent, kids):
    cells = pd.read_csv(report_dir / "cells.csv")
    md = (report_dir / "report.md").read_text()
    header = md.split("## What was trained")[1].split("##")[0]
    assert "test_efficientnet, weights random" in header and "3 epochs, " in header and "batch 4" in header
    assert "**cannot show**" in header  # the quick profile's note
    assert "<table>" in (report_dir / "report.html").read_text()
    for name, r in kids.items():
        if "h" not in name.split("-")[0]:
            continue
        row = cells[cells.run_id == r.info.run_id].iloc[0]
        assert row["test/H/speed_median"] == pytest.approx(r.data.metrics["test/H/speed_median"])
        assert f"{r.data.metrics['test/H/speed_median']:.3f}" in md
    assert {a.path for a in client.list_artifacts(parent.info.run_id, "report")} >= {
        "report/report.md",
        "report/cells.csv",
    }


@pytest.mark.parametrize("launcher", ["submitit_local_test"])  # local_parallel: the grid above
def test_other_launchers_run_a_tiny_grid(launcher, toy, tmp_path):
    """Under launchers that start cells side by side, a single-task cell listed under two strategies
    still trains once (the cells claim their config in the sweep folder)."""
    uri = empty_store(tmp_path / "mlflow.db")
    launch(
        tmp_path / "s",
        uri,
        "tasks=h,ph",
        "weighting=ew,rlw",
        f"data.root={toy['masks']}",
        f"hydra/launcher={launcher}",
    )
    _, kids = sweep_runs(client_for(uri), "s")
    assert {n: r.info.status for n, r in kids.items() if n.startswith("ph")} == {
        "ph-ew": "FINISHED",
        "ph-rlw": "FINISHED",
    }
    single = [r for n, r in kids.items() if n.startswith("h-")]
    assert len(single) == 1 and single[0].info.status == "FINISHED"


@pytest.mark.parametrize("launcher", ["local", "submitit_local_test"])
def test_a_sweep_with_a_failed_cell_exits_non_zero(launcher, toy, tmp_path):
    """S on a dataset without masks fails its cell (before training): the sweep still reports, and
    its summary and exit status say it (local_parallel: the grid test's third launch; SLURM's and
    Ray's launches: their own tests)."""
    uri = empty_store(tmp_path / "mlflow.db")
    log = launch(
        tmp_path / "s", uri, "tasks=hs", "weighting=ew", f"data.root={toy['nomasks']}",
        f"hydra/launcher={launcher}", rc=1,
    )  # fmt: skip
    assert "1 cells, 1 failed (0 trained, 1 failed)" in log and "1 FAILED cell: exit status 1" in log
    assert "Traceback" not in log
    _, kids = sweep_runs(client_for(uri), "s")
    assert {n: r.info.status for n, r in kids.items()} == {"hs-ew": "FAILED"}
    assert (tmp_path / "s" / "report" / "report.md").is_file()


def test_ctrl_c_leaves_no_run_running(toy, tmp_path):
    import signal
    import time

    uri = empty_store(tmp_path / "mlflow.db")
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    cmd = [
        TRAIN,
        "-m",
        "sweep=quick",
        f"hydra.sweep.dir={tmp_path / 's'}",
        "tracking.experiment_name=it",
        *TINY,
        "trainer.max_epochs=100000",  # cannot finish before the signal, however fast the machine
        "trainer.log_every_n_steps=1",
        "tasks=ph",
        "weighting=ew",
        f"data.root={toy['masks']}",
    ]
    client = client_for(uri)  # the store exists before the sweep writes to it
    exp_id = experiment_id(client, "it")
    # A shell's background job inherits SIGINT ignored, and Python then never raises
    # KeyboardInterrupt: give the sweep the default disposition, as an interactive terminal does.
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 120
    try:
        while time.time() < deadline:  # until the cell has logged a training step
            time.sleep(1)
            parent = tracking.latest_parent(client, exp_id)
            kids = tracking.children(client, exp_id, parent) if parent else []
            if kids and client.get_run(kids[0].info.run_id).data.metrics:
                break
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        proc.kill()
    parent, kids = sweep_runs(client, "s")
    assert kids["ph-ew"].info.status == "KILLED"
    assert parent.info.status == "KILLED"


# The runs table's header and value cells as laid out: column id, box, text, and whether the text is
# shown whole: each text run's box lies within every box of the cell that clips (overflow not
# visible; an ellipsis is painted over a run that does not fit, its layout box stays whole).
TABLE_JS = """(() => {
  const whole = c => {
    const walk = document.createTreeWalker(c, NodeFilter.SHOW_TEXT);
    for (let n = walk.nextNode(); n; n = walk.nextNode()) {
      const range = document.createRange();
      range.selectNodeContents(n);
      const t = range.getBoundingClientRect();
      if (!n.textContent.trim() || t.width === 0) continue;
      for (let e = n.parentElement; e && c.contains(e); e = e.parentElement) {
        const b = e.getBoundingClientRect();
        if (getComputedStyle(e).overflowX !== 'visible' && (t.left < b.left - 0.5 || t.right > b.right + 0.5))
          return false;
      }
    }
    return true;
  };
  const laid = c => {
    const r = c.getBoundingClientRect();
    return {id: c.getAttribute('col-id'), left: r.left, right: r.right, top: r.top, bottom: r.bottom,
            text: c.innerText.trim(), whole: whole(c)};
  };
  return {html: document.documentElement.outerHTML,
          headers: [...document.querySelectorAll('.ag-header-cell[col-id]')].map(laid),
          cells: [...document.querySelectorAll('.ag-row .ag-cell[col-id]')].map(laid)};
})()"""


def _check_in_a_browser(client, log, parent, kids, tmp_path):
    """The URL the sweep prints opens MLflow's runs table on this sweep's cells, in headless
    Chromium: each pose head's median, interval bounds and IQR side by side in that order, every
    name shown whole (measured in the laid-out page, and its label painted in the screenshot), the
    stored values displayed exactly and whole; the parent's report.html, as the server hands it
    out, shows Table 3's numbers."""
    import re
    import urllib.request

    from PIL import Image

    from mtlpose.sweep import ui
    from tests.helpers import browser

    if browser.chromium() is None:
        warnings.warn("chromium is not installed: the URL is not opened in a browser", stacklevel=2)
        return
    url = re.search(r"(http://127\.0\.0\.1:\d+/#/experiments/\d+/runs\?viewStateShareKey=\S+)", log).group(1)
    shots = REPO / "outputs" / "test-artifacts"
    shots.mkdir(parents=True, exist_ok=True)
    heads = ["H", "P"]
    wanted = [c for c in ui.columns(heads) if c.startswith("metrics.")]
    header = '`.ag-header-cell[col-id="${CSS.escape(id)}"]`'
    rows = "document.querySelectorAll('.ag-center-cols-container .ag-row').length"
    ready = f"{json.dumps(wanted)}.every(id => document.querySelector({header})) && {rows} >= {len(kids)}"
    shot = shots / "mlflow_runs.png"
    page = browser.evaluate(url, TABLE_JS, ready=ready, screenshot=shot, size=(3000, 900))
    dom, cells = page["html"], {h["id"]: h for h in page["headers"]}
    image = Image.open(shot).convert("L")
    for head in heads:
        row = [cells[c] for c in wanted if f"/{head}/" in c]
        assert [h["text"] for h in row] == [runs.test_key(head, m) for m in ui.VIEW_METRICS]
        for a, b in itertools.pairwise(row):  # side by side, median first
            assert a["left"] < b["left"] and abs(a["right"] - b["left"]) <= 1, (a, b)
        for h in row:
            assert h["whole"], f"{h['text']!r} is cut at {h['right'] - h['left']:.0f} px"
            box = image.crop((round(h["left"]), round(h["top"]), round(h["right"]), round(h["bottom"])))
            assert box.getextrema()[0] < 128, f"{h['text']!r}: no label painted in {shot}"
    values = [c for c in page["cells"] if c["id"] in wanted and c["text"] not in ("", "-")]
    assert values and all(c["whole"] for c in values), [c["text"] for c in values if not c["whole"]]
    for name, run in kids.items():
        assert run.info.run_name in dom
        for key in ("test/H/speed_median", "test/P/speed_median"):
            if key in run.data.metrics:
                assert repr(run.data.metrics[key]) in dom, (name, key)  # the stored value, as displayed
    assert parent.data.tags["mlflow.runName"] not in dom  # the cells alone, not the parent row

    # The artifact as the server hands it out (a download, which a headless page load would not
    # render), then rendered from disk.
    page = f"{client.tracking_uri}/get-artifact?path=report/report.html&run_uuid={parent.info.run_id}"
    with urllib.request.urlopen(page, timeout=30) as r:
        (tmp_path / "report.html").write_bytes(r.read())
    html = browser.evaluate(
        (tmp_path / "report.html").as_uri(),
        "document.documentElement.outerHTML",
        screenshot=shots / "report_html.png",
    )
    table3 = pd.read_csv(tmp_path / "s1" / "report" / "table3.csv").set_index("model")
    shown = html.split("Table 3")[1].split("Fig. 3")[0]
    for model in ("P", "H"):
        assert f"<td>{table3.loc[model, 'median']:.3f} [" in shown, model


@pytest.mark.parametrize(
    ("launcher", "uri", "extra", "says"),
    [
        ("slurm", "sqlite", [], "the SLURM launcher runs the jobs on other nodes"),
        ("ray_cluster", "sqlite", [], "the Ray launcher runs the jobs on other nodes"),
        ("ray_cluster", "http://127.0.0.1:9", ["trainer=gpu"], "a Ray task that asks for no GPU sees every"),
    ],
)
def test_a_cluster_launch_that_cannot_work_is_refused_before_anything_starts(
    launcher, uri, extra, says, toy, tmp_path
):
    """A store on this machine's disk under SLURM or Ray, or GPU cells whose Ray tasks ask for no
    GPU: the launch stops with the reason and the setting to change, before it submits a job, starts
    Ray or opens a run (the sqlite store stays empty)."""
    if uri == "sqlite":
        uri = empty_store(tmp_path / "mlflow.db")
    out = launch(
        tmp_path / "s", uri, "tasks=ph", "weighting=ew", f"data.root={toy['masks']}",
        f"hydra/launcher={launcher}", *extra, rc=1,
    )  # fmt: skip
    assert "the sweep cannot start (no job was launched): " in out and says in out, out[-3000:]
    assert ("MLFLOW_TRACKING_URI" in out) == (not extra)
    assert "Traceback" not in out and "Ray" not in out.split("cannot start")[0]
    assert not (tmp_path / "s" / ".submitit").exists() and not list((tmp_path / "s").glob("0-*"))
    if uri.startswith("sqlite"):
        client = client_for(uri)
        assert not client.search_runs([e.experiment_id for e in client.search_experiments()])
