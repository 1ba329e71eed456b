"""The sweep end to end: Hydra multirun -> MLflow parent + children -> report; relaunch; failures."""

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from mtlpose.data.toy import write_toy_dataset
from mtlpose.sweep import tracking
from tests.overrides import TINY_MODEL

REPO = Path(__file__).resolve().parents[2]
TRAIN = str(Path(sys.executable).parent / "mtlpose-train")
TINY = [
    *TINY_MODEL,
    "trainer.max_epochs=1",
    "trainer.check_val_every_n_epoch=1",  # the quick profile validates every third epoch
    "++trainer.limit_train_batches=2",
    "data.batch_size=4",
    "tracking.log_model=false",
    "hydra.sweeper.extra=[]",  # the grid alone; test_the_grid_trains_its_seed_and_check_cells runs them
]

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    base = tmp_path_factory.mktemp("sweepdata")
    return {
        "masks": write_toy_dataset(base / "masks"),
        "nomasks": write_toy_dataset(base / "nomasks", masks=False),
    }


def launch(sweep_dir, uri, *overrides, grid="quick"):
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    env.pop("MTLPOSE_SWEEP_ID", None)
    cmd = [
        TRAIN,
        "-m",
        f"sweep={grid}",
        f"hydra.sweep.dir={sweep_dir}",
        "tracking.experiment_name=it",
        *TINY,
        *overrides,
    ]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-5000:]
    return out.stdout + out.stderr


def sweep_runs(client, sweep_id):
    exp_id = tracking.experiment_id(client, "it")
    parent = tracking.find_parent(client, exp_id, sweep_id)
    assert parent, f"no parent run for {sweep_id}"
    return client.get_run(parent), {
        f"{r.data.tags['tasks']}-{r.data.tags['weighting']}": r
        for r in tracking.children(client, exp_id, parent)
    }


def test_grid_on_a_real_server_relaunch_and_failure(mlflow_server, toy, tmp_path):
    client = tracking.client_for(mlflow_server)
    log = launch(
        tmp_path / "s1", mlflow_server, "tasks=ph,hb", "weighting=ew,dwa", f"data.root={toy['masks']}"
    )
    parent, kids = sweep_runs(client, "s1")
    # The console: a header, one line per cell with its score and interval, a summary; no chatter
    assert "4 jobs" in log and mlflow_server in log
    for name in ("ph-ew-s0", "ph-dwa-s0", "hb-ew-s0", "hb-dwa-s0"):
        line = next(x for x in log.splitlines() if f"/4] {name}" in x)
        h = kids[name[:-3]].data.metrics["test/H/speed_median"]
        assert f"H {h:.3f} [" in line
    assert "sweep done in" in log and "0 failed" in log and "report.md" in log
    assert "/runs?viewStateShareKey=s1" in log and "mlflow ui" not in log  # a server: its own URL
    for chatter in ("GPU available", "Tip:", "LeafSpec", "limit_val_batches"):
        assert chatter not in log, chatter
    job_log = next((tmp_path / "s1").glob("*-ph-ew-s0/train.log")).read_text()
    assert "GPU available" in job_log  # kept in the cell's own log
    assert parent.info.status == "FINISHED" and parent.data.tags["grid"] == "quick"
    assert sorted(kids) == ["hb-dwa", "hb-ew", "ph-dwa", "ph-ew"]
    for name, r in kids.items():
        assert r.info.status == "FINISHED", (name, r.data.tags.get("error"))
        assert {"tasks", "weighting", "seed", "profile", "git_sha", "config_hash"} <= set(r.data.tags)
        assert r.data.tags["profile"] == "quick" and r.data.tags["seed"] == "0"
        assert "test/H/speed_median" in r.data.metrics and "test/H/speed_iqr" in r.data.metrics
        assert ("test/P/speed_median" in r.data.metrics) == name.startswith("ph")
    cells = pd.read_csv(tmp_path / "s1" / "report" / "cells.csv")
    md = (tmp_path / "s1" / "report" / "report.md").read_text()
    header = md.split("## What was trained")[1].split("##")[0]
    assert "test_efficientnet, weights random" in header and "1 epochs, 2 steps, batch 4" in header
    assert "**cannot show**" in header  # the quick profile's note
    assert "<table>" in (tmp_path / "s1" / "report" / "report.html").read_text()
    for name, r in kids.items():
        row = cells[(cells.tasks + "-" + cells.weighting) == name].iloc[0]
        assert row["test/H/speed_median"] == pytest.approx(r.data.metrics["test/H/speed_median"])
        assert f"{r.data.metrics['test/H/speed_median']:.3f}" in md
    assert {a.path for a in client.list_artifacts(parent.info.run_id, "report")} >= {
        "report/report.md",
        "report/cells.csv",
    }

    # relaunching the same grid trains nothing: every cell is recorded as reused
    log = launch(
        tmp_path / "s2", mlflow_server, "tasks=ph,hb", "weighting=ew,dwa", f"data.root={toy['masks']}"
    )
    _, again = sweep_runs(client, "s2")
    assert sorted(again) == sorted(kids)
    for name, r in again.items():
        assert r.info.status == "FINISHED" and r.data.tags["reused_from"] == kids[name].info.run_id
        assert r.data.metrics["test/H/speed_median"] == kids[name].data.metrics["test/H/speed_median"]
    assert "Epoch 0" not in log and "reused" in log

    # a cell that fails (S on a dataset without masks) is recorded FAILED; the others finish
    launch(tmp_path / "s3", mlflow_server, "tasks=h,ph,hb,hs", "weighting=ew", f"data.root={toy['nomasks']}")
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


def test_the_grid_trains_its_seed_and_check_cells(toy, tmp_path):
    """The quick grid's extra cells: a second seed of P and PH-EW, PH-EW stopped after a third of the
    schedule; the report's A/A pairs, power check and claims come from them, and every cell carries
    its interval's bounds for the MLflow view."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    extra = [o for o in TINY if not o.startswith("hydra.sweeper.extra")]
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    env.pop("MTLPOSE_SWEEP_ID", None)
    cmd = [TRAIN, "-m", "sweep=quick", f"hydra.sweep.dir={tmp_path / 's'}", "tracking.experiment_name=it"]
    cmd += [*extra, "trainer.max_epochs=3", "tasks=p,ph", "weighting=ew", f"data.root={toy['masks']}"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "5 jobs" in out.stdout and "ph-ew-s0-early" in out.stdout
    client = tracking.client_for(uri)
    _, kids = sweep_runs(client, "s")
    runs = tracking.children(client, tracking.experiment_id(client, "it"), _.info.run_id)
    names = sorted(r.info.run_name for r in runs)
    assert names == ["p-ew-s0", "p-ew-s1", "ph-ew-s0", "ph-ew-s0-early", "ph-ew-s1"]
    early = next(r for r in runs if r.info.run_name.endswith("early"))
    assert early.data.tags["stop_after"] == "0.34" and early.data.metrics["train/steps"] == 2  # 1 of 3 epochs
    full = next(r for r in runs if r.info.run_name == "ph-ew-s0")
    assert full.data.metrics["train/steps"] == 6 and "weight/acting_share" in full.data.metrics
    assert {"test/P/speed_median_lo", "test/P/speed_median_hi", "test/H/speed_median_lo"} <= set(
        full.data.metrics
    )
    rep = tmp_path / "s" / "report"
    aa = pd.read_csv(rep / "aa.csv")
    assert sorted(zip(aa.config, aa["head"], strict=True)) == [("P", "P"), ("PH-EW", "H"), ("PH-EW", "P")]
    power = pd.read_csv(rep / "power.csv")
    assert sorted(power["head"]) == ["H", "P"]
    claims = pd.read_csv(rep / "claims.csv")
    assert claims.loc[claims.claim == "H helps P", "evidence"].iloc[0].startswith("P; PH vs P")
    md = (rep / "report.md").read_text()
    assert "A/A check" in md and "Power" in md and "The paper's claims" in md


@pytest.mark.parametrize("launcher", ["local_parallel", "submitit_local_test"])
def test_other_launchers_run_a_tiny_grid(launcher, toy, tmp_path):
    """Under launchers that start cells side by side, a single-task cell listed under two strategies
    still trains once (the cells claim their config in the sweep folder)."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    launch(
        tmp_path / "s",
        uri,
        "tasks=h,ph",
        "weighting=ew,rlw",
        f"data.root={toy['masks']}",
        f"hydra/launcher={launcher}",
    )
    _, kids = sweep_runs(tracking.client_for(uri), "s")
    assert {n: r.info.status for n, r in kids.items() if n.startswith("ph")} == {
        "ph-ew": "FINISHED",
        "ph-rlw": "FINISHED",
    }
    single = [r for n, r in kids.items() if n.startswith("h-")]
    assert len(single) == 1 and single[0].info.status == "FINISHED"


def test_ctrl_c_leaves_no_run_running(toy, tmp_path):
    import signal
    import time

    uri = f"sqlite:///{tmp_path}/mlflow.db"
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
    client = tracking.client_for(uri)  # the store exists before the sweep writes to it
    exp_id = tracking.experiment_id(client, "it")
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


def _chromium(url: str, *, screenshot=None, size="1600,900") -> str:
    """The DOM of ``url`` after headless Chromium rendered it (the app's scripts ran); optionally a PNG."""
    import shutil
    import tempfile

    exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("Debian's chromium is not installed (make install installs it where apt-get works)")
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--window-size={size}",
        "--virtual-time-budget=20000",
    ]
    with tempfile.TemporaryDirectory() as profile:
        flags.append(f"--user-data-dir={profile}")
        if screenshot is not None:
            subprocess.run([exe, *flags, f"--screenshot={screenshot}", url], capture_output=True, timeout=120)
        out = subprocess.run([exe, *flags, "--dump-dom", url], capture_output=True, text=True, timeout=120)
    return out.stdout


def test_the_printed_url_opens_the_sweep_in_a_real_browser(mlflow_server, toy, tmp_path):
    """The URL the sweep prints opens MLflow's runs table on this sweep's cells with their SPEED
    columns, in headless Chromium; the parent's report.html shows Table 3's numbers."""
    import re

    client = tracking.client_for(mlflow_server)
    log = launch(tmp_path / "ui", mlflow_server, "tasks=h,ph", "weighting=ew", f"data.root={toy['masks']}")
    url = re.search(r"(http://127\.0\.0\.1:\d+/#/experiments/\d+/runs\?viewStateShareKey=\S+)", log).group(1)
    parent, kids = sweep_runs(client, "ui")
    shots = REPO / "outputs" / "test-artifacts"
    shots.mkdir(parents=True, exist_ok=True)
    dom = _chromium(url, screenshot=shots / "mlflow_runs.png")
    assert "test/H/speed_median" in dom and "test/P/speed_median" in dom  # the columns are shown
    for name, run in kids.items():
        assert f"{name}-s0" in dom
        assert repr(run.data.metrics["test/H/speed_median"]) in dom  # the stored value, as displayed
    assert parent.data.tags["mlflow.runName"] not in dom  # the cells alone, not the parent row

    # The artifact as the server hands it out (a download, which a headless page load would not
    # render), then rendered from disk.
    import urllib.request

    page = f"{mlflow_server}/get-artifact?path=report/report.html&run_uuid={parent.info.run_id}"
    with urllib.request.urlopen(page, timeout=30) as r:
        (tmp_path / "report.html").write_bytes(r.read())
    html = _chromium((tmp_path / "report.html").as_uri(), screenshot=shots / "report_html.png")
    h = kids["h-ew"].data.metrics["test/H/speed_median"]
    table3 = html.split("Table 3")[1].split("Fig. 3")[0]
    assert f"<td>{h:.3f} [" in table3
