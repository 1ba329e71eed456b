"""Stopping a sweep as a user does (signals to the launching process or its group, under the real
launchers), a launcher killed outright, a relaunch into the same folder, and a fresh store opened
by several jobs at once."""

import multiprocessing as mp
import os
import re
import signal
import subprocess
import time

import pandas as pd
import pytest

from mtlpose import runs
from mtlpose.record import tracking
from mtlpose.record.store import client_for, experiment_id
from tests.helpers.processes import session_processes
from tests.helpers.stores import empty_store
from tests.helpers.sweeps import TINY, TRAIN, sweep_runs

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ENDLESS = ["trainer.max_epochs=100000", "trainer.log_every_n_steps=1"]  # cannot finish before the signal


def _start(tmp_path, uri, *overrides):
    """The sweep in a session (process group) of its own, with SIGINT's default disposition as in
    a terminal; its console goes to ``<tmp>/console.log``."""
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    for k in ("MTLPOSE_SWEEP_ID", "MTLPOSE_SWEEP_PID", "MTLPOSE_SWEEP_PARENT"):
        env.pop(k, None)
    cmd = [TRAIN, "-m", "sweep=quick", f"hydra.sweep.dir={tmp_path / 's'}", "tracking.experiment_name=it"]
    log = open(tmp_path / "console.log", "a")
    return subprocess.Popen(
        [*cmd, *TINY, *overrides],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _job_lines(log: str) -> list[str]:
    return [x for x in log.splitlines() if re.match(r"\[\s*\d+/\d+\] ", x)]


def _wait_until(cond, timeout_s, what, proc=None):
    deadline = time.time() + timeout_s
    while not cond():
        if time.time() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the sweep ended (rc {proc.returncode}) before {what}")
        time.sleep(0.5)


def _training(client, n=1):
    """Whether ``n`` cells of the latest launch have logged a training step."""
    exp_id = experiment_id(client, "it")
    parent = tracking.latest_parent(client, exp_id)
    kids = tracking.children(client, exp_id, parent) if parent else []
    return sum(1 for k in kids if any(m.startswith("train/") for m in k.data.metrics)) >= n


def _stop(proc, send, within_s):
    """Send the signal; within ``within_s`` no process of the sweep's session may be left."""
    try:
        send()
        t0 = time.time()
        proc.wait(timeout=within_s)
        _wait_until(
            lambda: not session_processes(proc.pid), within_s - (time.time() - t0), "the sweep's processes"
        )
    finally:
        left = session_processes(proc.pid)
        if left:
            os.killpg(proc.pid, signal.SIGKILL)
    assert not left, left


CASES = {
    # launcher, signal, to the group
    "sigterm-parallel": ("local_parallel", signal.SIGTERM, False),
    "sighup-parallel": ("local_parallel", signal.SIGHUP, False),
    "sigint-group-parallel": ("local_parallel", signal.SIGINT, True),
    "sigterm-local": ("local", signal.SIGTERM, False),
    "sigterm-submitit": ("submitit_local_test", signal.SIGTERM, False),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_signal_stops_the_whole_sweep(case, toy, tmp_path):
    launcher, signum, group = CASES[case]
    uri = empty_store(tmp_path / "mlflow.db")
    client = client_for(uri)
    experiment_id(client, "it")
    parallel = launcher != "local"
    proc = _start(
        tmp_path, uri, *ENDLESS, "tasks=ph,hb,pb", "weighting=ew", f"data.root={toy['masks']}",
        f"hydra/launcher={launcher}",
    )  # fmt: skip
    _wait_until(lambda: _training(client, 2 if parallel else 1), 150, "cells training", proc)
    _stop(proc, lambda: (os.killpg if group else os.kill)(proc.pid, signum), within_s=10)
    parent, kids = sweep_runs(client, "s")
    assert parent.info.status == "KILLED"
    assert {r.info.status for r in kids.values()} == {"KILLED"}, {
        n: (r.info.status, r.data.tags.get(runs.ERROR)) for n, r in kids.items()
    }
    log = (tmp_path / "console.log").read_text()
    lines = _job_lines(log)
    assert all("KILLED" in x for x in lines), log[-3000:]
    if launcher == "submitit_local_test":  # submitit starts every job at once: one may die before its run
        assert len(kids) <= len(lines) == 3
    else:  # nothing started after the signal
        assert len(kids) == len(lines) == (2 if parallel else 1), log[-3000:]
    n = len(lines)
    assert f"{n} cells, {n} failed (0 trained, {n} killed)" in log
    assert "Traceback" not in log, log[-3000:]  # not the worker pool's internals either


def test_workers_of_a_killed_launcher_stop_themselves(toy, tmp_path):
    """SIGKILL: the launcher cleans nothing up; its workers notice and end, their runs KILLED."""
    uri = empty_store(tmp_path / "mlflow.db")
    client = client_for(uri)
    experiment_id(client, "it")
    proc = _start(tmp_path, uri, *ENDLESS, "tasks=ph,hb,pb", "weighting=ew", f"data.root={toy['masks']}")
    _wait_until(lambda: _training(client, 2), 150, "cells training", proc)
    _stop(proc, lambda: proc.send_signal(signal.SIGKILL), within_s=30)
    parent, kids = sweep_runs(client, "s")
    assert parent.info.status == "KILLED"
    assert len(kids) == 2 and {r.info.status for r in kids.values()} == {"KILLED"}


def test_relaunch_shows_its_own_jobs_resumes_and_reuses(toy, tmp_path):
    """Launch 1 (one job at a time): H finishes, PH is interrupted after a checkpoint. Launch 2 into
    the same folder: H reused with the original's numbers and interval, PH resumed and finished,
    the console shows this launch's two jobs and a summary that agrees with them."""
    uri = empty_store(tmp_path / "mlflow.db")
    client = client_for(uri)
    exp_id = experiment_id(client, "it")
    args = [
        "trainer.max_epochs=100000",
        "++trainer.max_time=00:00:00:08",  # each cell trains 8 s
        "tasks=h,ph",
        "weighting=ew",
        f"data.root={toy['masks']}",
        "hydra/launcher=local",
    ]
    proc = _start(tmp_path, uri, *args)
    try:
        ckpt = lambda: list((tmp_path / "s").glob("1-ph-ew-s0/checkpoints/*.ckpt"))  # noqa: E731
        _wait_until(ckpt, 200, "a checkpoint of the second cell", proc)
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    first_parent = tracking.find_parent(client, exp_id, "s")
    first = {r.data.tags["tasks"]: r for r in tracking.children(client, exp_id, first_parent)}
    assert first["h"].info.status == "FINISHED" and first["ph"].info.status == "KILLED"
    (tmp_path / "console.log").write_text("")

    proc = _start(tmp_path, uri, *args)
    assert proc.wait(timeout=300) == 0
    log = (tmp_path / "console.log").read_text()
    parent, kids = sweep_runs(client, "s")
    assert parent.info.run_id != first_parent and parent.info.status == "FINISHED"
    lines = _job_lines(log)
    assert len(lines) == 2, log
    h_line = next(x for x in lines if "h-ew-s0" in x and "ph-" not in x)
    ph_line = next(x for x in lines if "ph-ew-s0" in x)
    assert "reused" in h_line and "FAILED" not in log and "KILLED" not in log
    epoch = int(kids["ph-ew"].data.tags["resumed_from_epoch"])
    assert epoch >= 1 and f"resumed from epoch {epoch}" in ph_line
    assert kids["ph-ew"].info.run_id == first["ph"].info.run_id  # the interrupted run, finished
    assert kids["ph-ew"].info.status == "FINISHED"
    assert "2 cells, 0 failed (1 trained, 1 reused)" in log and "MLflow holds" not in log

    # the reused row is the original's: metrics (all of them), and the interval from its CSV
    reused, orig = kids["h-ew"], first["h"]
    assert reused.data.tags["reused_from"] == orig.info.run_id
    # ... less the bounds of its interval, which each launch's report logs on its own cells
    trained = {k: v for k, v in reused.data.metrics.items() if not k.endswith(("_lo", "_hi"))}
    assert trained == pytest.approx(orig.data.metrics)
    assert {"train/steps", "time/fit_s", "test/H/speed_iqr"} <= set(reused.data.metrics)
    cells = pd.read_csv(tmp_path / "s" / "report" / "cells.csv").set_index("tasks")
    assert cells.loc["h", "test/H/speed_median"] == pytest.approx(orig.data.metrics["test/H/speed_median"])
    assert cells.loc["h", "train/steps"] == orig.data.metrics["train/steps"]
    md = (tmp_path / "s" / "report" / "report.md").read_text()
    h = orig.data.metrics["test/H/speed_median"]
    table3 = md.split("Table 3")[1].split("Fig.")[0]
    assert f"{h:.3f} [" in table3  # a bootstrap interval from the original run's per-image CSV


def _open_store(uri, barrier, errors):
    try:
        barrier.wait(timeout=60)
        client_for(uri).search_experiments()  # a job's first call: opens the store
    except Exception as e:  # noqa: BLE001
        errors.put(f"{type(e).__name__}: {e}")


def test_four_jobs_open_a_new_store_at_once(tmp_path):
    """The code path every job takes on a new sqlite store (client_for: create and migrate),
    from 4 processes released together, 10 times: no failure."""
    ctx = mp.get_context("fork")
    for i in range(10):
        uri = f"sqlite:///{tmp_path}/store{i}/mlflow.db"
        barrier, errors = ctx.Barrier(4), ctx.Queue()
        procs = [ctx.Process(target=_open_store, args=(uri, barrier, errors)) for _ in range(4)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=120)
        assert [p.exitcode for p in procs] == [0] * 4
        found = []
        while not errors.empty():
            found.append(errors.get())
        assert not found, (i, found)
        assert client_for(uri).search_experiments()


def _outside_client(uri, barrier, errors):
    """Any MLflow client of the same file (the UI, a notebook): MLflow's own code path, no lock of ours."""
    from mlflow.tracking import MlflowClient

    try:
        barrier.wait(timeout=60)
        MlflowClient(tracking_uri=uri).search_experiments()
    except Exception as e:  # noqa: BLE001
        errors.put(f"outside: {type(e).__name__}: {e}")


def _sweep_setup(uri, barrier, errors):
    """What a sweep's start does to the store: open it, its experiment, the parent run."""
    try:
        barrier.wait(timeout=60)
        client = client_for(uri)
        client.create_run(experiment_id(client, "it"))
    except Exception as e:  # noqa: BLE001
        errors.put(f"sweep: {type(e).__name__}: {e}")


def test_an_outside_client_opening_a_new_store_as_the_sweep_starts_breaks_neither(tmp_path):
    """Released together on a new sqlite file, 10 times: the sweep's setup and an outside client
    both succeed (the sweep migrates a private copy and links it in, or waits for the other's)."""
    ctx = mp.get_context("fork")
    for i in range(10):
        uri = f"sqlite:///{tmp_path}/store{i}/mlflow.db"
        barrier, errors = ctx.Barrier(2), ctx.Queue()
        procs = [ctx.Process(target=f, args=(uri, barrier, errors)) for f in (_outside_client, _sweep_setup)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=120)
        found = []
        while not errors.empty():
            found.append(errors.get())
        assert not found and [p.exitcode for p in procs] == [0, 0], (i, found)
        assert len(client_for(uri).search_runs([experiment_id(client_for(uri), "it")])) == 1
