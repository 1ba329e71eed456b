"""``hydra/launcher=slurm`` against a real single-node SLURM on loopback (munged, MariaDB, slurmdbd,
slurmctld, slurmd: :mod:`tests.helpers.slurm`), shrunk to the CPU, the jobs logging to a real
``mlflow server``: a time limit that requeues a cell, a stop through the scheduler, and a job
cancelled on its own (the documented launches, a cell on two tasks among them, run in
tests/sweep/test_docs_clusters.py)."""

import os
import re
import signal
import subprocess
import time

import pytest

from mtlpose import runs
from mtlpose.record import tracking
from mtlpose.record.store import client_for, experiment_id
from tests.helpers import slurm
from tests.helpers.sweeps import TINY, TRAIN

pytestmark = [pytest.mark.integration, pytest.mark.slow]

# The launcher's resources shrunk to the test cluster's 1-CPU slots; everything else as configured.
CPU_SLOTS = [
    "hydra/launcher=slurm",
    f"hydra.launcher.partition={slurm.PARTITION}",
    "hydra.launcher.gpus_per_node=0",
    "hydra.launcher.cpus_per_task=1",
    "hydra.launcher.mem_gb=1",
    "hydra.launcher.timeout_min=5",
    "hydra.launcher.signal_delay_s=5",
]
ENDLESS = ["trainer.max_epochs=100000", "trainer.log_every_n_steps=1"]  # trains until stopped


def _start(tmp_path, cluster, server, exp, *overrides, grid="quick", extra=TINY):
    """The sweep in its own session, as from a terminal (SIGINT's default disposition), logging to
    the tracking server; its console in ``<tmp>/console.log``."""
    env = {**cluster.env, "MLFLOW_TRACKING_URI": server}
    for k in ("MTLPOSE_SWEEP_ID", "MTLPOSE_SWEEP_PID", "MTLPOSE_SWEEP_PARENT"):
        env.pop(k, None)
    cmd = [TRAIN, "-m", f"sweep={grid}", f"hydra.sweep.dir={tmp_path / 's'}",
           f"tracking.experiment_name={exp}", *extra, *overrides]  # fmt: skip
    return subprocess.Popen(
        cmd, env=env, stdout=open(tmp_path / "console.log", "w"), stderr=subprocess.STDOUT,
        start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip


def _finish(proc, tmp_path, timeout_s=300) -> tuple[int, str]:
    try:
        rc = proc.wait(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return rc, (tmp_path / "console.log").read_text()


def _lines(log: str) -> list[str]:
    return [x for x in log.splitlines() if re.match(r"\[\s*\d+/\d+\] ", x)]


def _cells(server, exp):
    """The launch's parent run and its cells (MLflow runs) by run name."""
    client = client_for(server)
    exp_id = experiment_id(client, exp)
    parent = tracking.latest_parent(client, exp_id)
    assert parent, f"no parent run in experiment {exp}"
    kids = tracking.children(client, exp_id, parent)
    return client.get_run(parent), {r.info.run_name: r for r in kids}, len(client.search_runs([exp_id]))


def _array_of(tmp_path) -> str:
    """The SLURM id of the launch's jobs (an array's; a launch of one job submits a plain job)."""
    (job,) = [p.name for p in (tmp_path / "s" / ".submitit").iterdir() if p.name.isdigit()]
    return job


def _states(cluster, tmp_path) -> dict[str, str]:
    """The launch's jobs (array tasks) as SLURM's accounting has them: {id: state}."""
    job = _array_of(tmp_path)
    out = cluster.run("sacct", "-n", "-X", "-P", "-o", "JobID,State", "-j", job)
    return dict(line.split("|")[:2] for line in out.split() if "|" in line)


def _wait_until(cond, timeout_s, what, proc):
    deadline = time.time() + timeout_s
    while not cond():
        if time.time() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        if proc.poll() is not None:
            raise AssertionError(f"the sweep ended (rc {proc.returncode}) before {what}")
        time.sleep(0.5)


def test_a_cell_past_its_time_limit_is_requeued_resumes_and_is_reported_once(
    cluster, mlflow_server, toy_root, tmp_path
):
    """A 1-minute limit: SLURM signals the job before it (``--signal=USR2@5``), submitit requeues it,
    the requeued start resumes from checkpoints/last.ckpt into the same run and finishes. The cell
    is too slow for its first allocation: after its first epoch it waits there for the signal."""
    proc = _start(
        tmp_path, cluster, mlflow_server, "requeue", *CPU_SLOTS, "hydra.launcher.timeout_min=1",
        f"data.root={toy_root}", "tasks=ph", "weighting=ew", "trainer.max_epochs=2",
        "+callbacks.stall._target_=tests.helpers.callbacks.StallInFirstAllocation",
        "reuse=never",  # sources edited while the cell waits must not make it train from the start
    )  # fmt: skip
    rc, log = _finish(proc, tmp_path, timeout_s=400)
    assert rc == 0, log[-3000:]
    _, cells, _ = _cells(mlflow_server, "requeue")
    cell = cells["ph-ew-s0"]
    assert cell.info.status == "FINISHED", cell.data.tags.get(runs.ERROR)
    epoch = int(cell.data.tags[runs.RESUMED_FROM_EPOCH])
    assert epoch >= 1 and cell.data.metrics["train/steps"] == 4  # 2 epochs of 2 steps, over two starts
    job_log = next((tmp_path / "s").glob(".submitit/*/*_0_log.out")).read_text()
    assert "Requeued job" in job_log, job_log[-2000:]
    (line,) = _lines(log)
    assert "ph-ew-s0" in line and f"(resumed from epoch {epoch})" in line, log
    assert "KILLED" not in log and "1 cells, 0 failed (1 trained)" in log, log


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGHUP], ids=["sigint", "sighup"])
def test_a_stopped_sweep_cancels_its_jobs_through_the_scheduler(
    signum, cluster, mlflow_server, toy_root, tmp_path
):
    """Ctrl-C (or a dropped session's SIGHUP) to the launching process: ``scancel`` of the array, the
    jobs CANCELLED in SLURM's accounting, nothing left in the queue, the cells KILLED in MLflow:
    none trains on with its cell recorded KILLED."""
    exp = f"stop-{signal.Signals(signum).name.lower()}"
    n = 2 if signum == signal.SIGINT else 1
    proc = _start(
        tmp_path, cluster, mlflow_server, exp, *CPU_SLOTS, *ENDLESS, f"data.root={toy_root}",
        f"tasks={','.join(['ph', 'hb'][:n])}", "weighting=ew",
    )  # fmt: skip
    client = client_for(mlflow_server)

    def training():
        exp_id = experiment_id(client, exp)
        parent = tracking.latest_parent(client, exp_id)
        kids = tracking.children(client, exp_id, parent) if parent else []
        return sum(any(m.startswith("train/") for m in k.data.metrics) for k in kids) == n

    _wait_until(training, 180, "the cells training", proc)
    os.kill(proc.pid, signum)
    rc, log = _finish(proc, tmp_path, timeout_s=90)
    assert rc == 130, log[-3000:]
    array = _array_of(tmp_path)
    states = _states(cluster, tmp_path)
    assert len(states) == n and set(states.values()) == {"CANCELLED"}, states
    assert cluster.run("squeue", "-h", "-j", array).strip() == ""
    parent, cells, _ = _cells(mlflow_server, exp)
    assert parent.info.status == "KILLED" and len(cells) == n
    assert {r.info.status for r in cells.values()} == {"KILLED"}, log[-3000:]
    assert "scancel" in log and f"{n} cells, {n} failed (0 trained, {n} killed)" in log, log[-3000:]
    lines = _lines(log)
    assert len(lines) == n and all("KILLED" in x for x in lines), log[-3000:]


def test_a_job_cancelled_as_it_starts_is_reported_and_the_grid_goes_on(
    cluster, mlflow_server, toy_root, tmp_path
):
    """``scancel`` of one array task right after it starts, before it records anything: the other
    cell trains to FINISHED, the launch reports the lost job (FAILED, naming its SLURM state) and its
    summary, and exits non-zero (a FAILED cell)."""
    proc = _start(
        tmp_path, cluster, mlflow_server, "lost", *CPU_SLOTS, f"data.root={toy_root}", "tasks=ph,hb",
        "weighting=ew",
    )  # fmt: skip

    def first_running():
        folders = [p.name for p in (tmp_path / "s" / ".submitit").glob("*") if p.name.isdigit()]
        if not folders:
            return False
        out = cluster.run("squeue", "-h", "-o", "%i %T", "-j", folders[0], check=False)
        return f"{folders[0]}_0 RUNNING" in out

    _wait_until(first_running, 120, "the first job running", proc)
    array = _array_of(tmp_path)
    cluster.run("scancel", f"{array}_0")
    rc, log = _finish(proc, tmp_path)
    assert _states(cluster, tmp_path) == {f"{array}_0": "CANCELLED", f"{array}_1": "COMPLETED"}
    parent, cells, _ = _cells(mlflow_server, "lost")
    assert parent.info.status == "FINISHED"  # the launch went on to its end and its report
    assert cells["hb-ew-s0"].info.status == "FINISHED"
    assert cells.get("ph-ew-s0") is None or cells["ph-ew-s0"].info.status == "FAILED"
    lost = next(x for x in _lines(log) if "FAILED" in x)
    assert f"SLURM job {array}_0 ended CANCELLED" in lost, log[-3000:]
    assert "2 cells, 1 failed (1 trained, 1 failed)" in log and "Traceback" not in log, log[-3000:]
    assert (tmp_path / "s" / "report" / "report.md").is_file()
    assert rc != 0, log[-3000:]  # a sweep with a FAILED cell exits non-zero
