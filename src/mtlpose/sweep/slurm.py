"""A sweep's jobs on SLURM (``hydra/launcher=slurm``, submitit): their ids, how the launching
process cancels them, and the record of a job that ended without a result.

A SLURM job runs on a compute node and never sees the launching process: stopping the sweep means
``scancel`` of its jobs, by the ids submitit wrote in the sweep's submitit folder
(``${hydra.sweep.dir}/.submitit/<job id>/``). The scheduler sends each job SIGTERM (which the job
turns into its cell's KILLED record, :mod:`mtlpose.sweep.job`), SIGKILL after its ``KillWait``.
"""

from __future__ import annotations

import json
import logging
import re
import shutil
import subprocess
import time
from pathlib import Path

from mtlpose import runs
from mtlpose.sweep.console import status_file

__all__ = ["cancel", "is_slurm", "job_ids", "record_lost"]

log = logging.getLogger(__name__)

_ID = re.compile(r"^(\d+)(?:_|$)")  # <job id>/ (an array), <job id>_<task>_log.out, ...


def is_slurm(launcher_cfg) -> bool:
    """Whether a ``hydra.launcher`` config submits its jobs to SLURM (not submitit's local executor)."""
    target = str(launcher_cfg.get("_target_", "")).lower()
    return "submitit" in target and "slurm" in target


def _base_folder(submitit_folder: str) -> Path:
    """The folder that holds every job's submitit folder: the part of ``submitit_folder`` before the
    first component that names the job (``%j``, ``%A``)."""
    parts = Path(submitit_folder).parts
    for i, part in enumerate(parts):
        if "%" in part:
            return Path(*parts[:i])
    return Path(submitit_folder)


def job_ids(submitit_folder: str, since: float = 0.0) -> list[str]:
    """The SLURM job ids (an array's id names all its tasks) whose files submitit wrote under
    ``submitit_folder`` (the launcher's setting) at or after ``since`` (a launch's start: a relaunch
    into the same folder leaves the earlier launch's jobs alone)."""
    base = _base_folder(submitit_folder)
    ids: set[str] = set()
    try:
        entries = list(base.iterdir())
    except OSError:
        return []
    for p in entries:
        m = _ID.match(p.name)
        try:
            fresh = p.stat().st_mtime >= since - 1.0
        except OSError:
            continue
        if m and fresh:
            ids.add(m.group(1))
    return sorted(ids, key=int)


def _queued(ids: list[str]) -> list[str]:
    """The jobs (array tasks) of ``ids`` that SLURM still lists: pending, running or completing."""
    out = subprocess.run(
        ["squeue", "-h", "-o", "%i %T", "-j", ",".join(ids)], capture_output=True, text=True, timeout=30
    )
    return [line for line in out.stdout.splitlines() if line.strip()]


def cancel(submitit_folder: str, since: float = 0.0, wait_s: float = 60.0) -> list[str]:
    """``scancel`` every job of the launch (:func:`job_ids`), then wait up to ``wait_s`` until SLURM
    lists none of them (each records its cell KILLED as it ends). Returns the ids cancelled."""
    ids = job_ids(submitit_folder, since)
    if not ids:
        return []
    if shutil.which("scancel") is None:
        log.error("scancel is not on PATH: SLURM jobs %s of this sweep keep running", ", ".join(ids))
        return []
    out = subprocess.run(["scancel", *ids], capture_output=True, text=True, timeout=60)
    if out.returncode != 0:
        log.warning("scancel %s: %s", " ".join(ids), out.stderr.strip())
    deadline = time.monotonic() + wait_s
    left = _queued(ids)
    while left and time.monotonic() < deadline:
        time.sleep(0.5)
        left = _queued(ids)
    if left:
        log.warning("SLURM still lists %d jobs of this sweep after %.0f s: %s", len(left), wait_s, left)
    return ids


def record_lost(
    sweep_dir: str | Path,
    parent_id: str | None,
    job_num: int,
    overrides: list[str],
    job_id: str,
    state: str,
    log_file: str,
    tracking_uri: str | None,
) -> dict | None:
    """A job that ended without a result (cancelled, killed, crashed before or outside its cell's
    record): its status line, FAILED, unless the job wrote its own; its cell's run, when it had opened
    one under this launch and left it RUNNING, is marked FAILED with the reason. Returns the status
    written, or None when the job had written its own."""
    path = status_file(sweep_dir, parent_id, job_num)
    if path.is_file():
        return None
    folders = sorted(Path(sweep_dir).glob(f"{job_num}-*"))
    state = (state or "UNKNOWN").split()[0]  # sacct's "CANCELLED by <uid>"
    why = f"SLURM job {job_id} ended {state} without a result (its log: {log_file})"
    status: runs.StatusLine = {
        "job": job_num,
        "name": folders[0].name.split("-", 1)[1] if folders else f"job {job_num}",
        "status": "FAILED",
        "wall_s": _elapsed_s(job_id),
        "note": f"{why}; {' '.join(o for o in overrides if not o.startswith('hydra.'))}",
    }
    run_id = _run_of(folders[0]) if folders else None
    if run_id and tracking_uri:
        status["run_id"] = run_id
        _fail_run(tracking_uri, run_id, parent_id, why)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(status))
    return status


def _elapsed_s(job_id: str) -> float:
    """How long the job ran, by SLURM's accounting; 0 when it cannot say."""
    try:
        out = subprocess.run(
            ["sacct", "-n", "-X", "-P", "-o", "ElapsedRaw", "-j", job_id],
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
        return float(out.stdout.split()[0])
    except (OSError, subprocess.SubprocessError, IndexError, ValueError):
        return 0.0


def _run_of(folder: Path) -> str | None:
    file = folder / runs.RUN_ID_FILE
    return (file.read_text().strip() or None) if file.is_file() else None


def _fail_run(uri: str, run_id: str, parent_id: str | None, why: str) -> None:
    from mtlpose.record import store

    try:
        client = store.client_for(uri)
        run = client.get_run(run_id)
        if run.info.status == "RUNNING" and run.data.tags.get(runs.PARENT) == parent_id:
            client.set_tag(run_id, runs.ERROR, why)
            client.set_terminated(run_id, "FAILED")
    except Exception as e:  # noqa: BLE001 - the launch goes on with the other jobs
        log.error("could not record run %s FAILED: %s", run_id, e)
