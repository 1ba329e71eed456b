"""One grid cell as a Hydra job: the tracking run around the training, resume, failure records."""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from mtlpose import runs
from mtlpose.record import store, tracking
from mtlpose.sweep import front, gpus, lifecycle
from mtlpose.sweep.console import status_file
from mtlpose.sweep.launch_hooks import refuse_subprocess_ddp, sweep_id_of
from mtlpose.sweep.ranks import Ranks, job_ranks

log = logging.getLogger(__name__)

# (config, run id, the job's MLflow client) -> the test metrics: mtlpose.training.train.train
TrainFn = Callable[[DictConfig, str, Any], dict[str, float]]


# the stop signals a job handles itself: SIGINT raises KeyboardInterrupt by itself
INTERRUPTS = tuple(s for s in lifecycle.STOP_SIGNALS if s != signal.SIGINT)


def _sigterm_as_interrupt(signum, frame):  # SLURM preemption, `kill`, a closed terminal: KILLED like Ctrl-C
    for s in lifecycle.STOP_SIGNALS:  # one interrupt: recording KILLED is not cut short
        signal.signal(s, signal.SIG_IGN)

    def interrupt():
        raise KeyboardInterrupt(f"signal {signum}")

    if not store.writing(interrupt):  # inside a store write: raised when it is done
        interrupt()


def resume_epoch(out: Path) -> int | None:
    """The epoch an interrupted training goes on from (the epochs it had done): that of the
    ``checkpoints/last.ckpt`` in its output folder, else None (a fresh start)."""
    last = out / runs.LAST_CHECKPOINT
    if not last.is_file():
        return None
    try:
        import torch

        ckpt = torch.load(last, map_location="cpu", weights_only=True, mmap=True)
        return int(ckpt["epoch"]) + 1  # saved at the end of that epoch: the next one starts
    except Exception as e:  # noqa: BLE001 - an unreadable checkpoint is Lightning's error to raise
        log.warning("cannot read the epoch of %s: %s", last, e)
        return None


@dataclass
class _Job:
    """One job of a run or a multirun: where it stands, and its line for the sweep console."""

    cfg: DictConfig
    multirun: bool
    sweep_id: str | None
    parent_id: str | None  # the launch's parent run, named by the launching process (not to a Ray worker)
    out: Path
    resumed: int | None
    status: runs.StatusLine
    t0: float = field(default_factory=time.time)
    tasks: Ranks = field(default_factory=Ranks)  # the launcher's tasks of this job (rank 0: this one)
    requeued: bool = False  # SLURM requeued the job (a time limit, a preemption): its next start goes on
    client: Any = None  # the process's MLflow client (store.connect), handed to all the job calls

    @classmethod
    def of(cls, cfg: DictConfig) -> _Job:
        hc = HydraConfig.get()
        multirun = hc.mode == RunMode.MULTIRUN
        sweep_id = None
        if multirun:
            refuse_subprocess_ddp(cfg.trainer, hc.launcher)
            gpu = gpus.slot_for_job(cfg.trainer, hc.launcher, hc.sweep.dir)
            if gpu is not None:
                log.info(
                    "job %s trains on GPU %s (CUDA_VISIBLE_DEVICES) of its worker's slot", hc.job.num, gpu
                )
            # Launchers that recompose the config in a worker may see another ${now:} than the parent did.
            sweep_id = os.environ.get(runs.SWEEP_ENV, sweep_id_of(hc.sweep.dir))
        out = Path(cfg.paths.output_dir)
        resumed = resume_epoch(out)
        # hydra.job.num is set in a multirun only (a single run leaves it missing)
        status: runs.StatusLine = {"job": int(hc.job.num) if multirun else 0, "status": "FAILED"}
        if resumed is not None:
            status[runs.RESUMED_FROM_EPOCH] = resumed
        parent_id = os.environ.get(runs.PARENT_ENV) if multirun else None
        return cls(cfg, multirun, sweep_id, parent_id, out, resumed, status)

    def record(self):
        hc = HydraConfig.get()
        return tracking.cell_record(
            self.client,
            self.cfg,
            dict(hc.runtime.choices),
            self.sweep_id,
            swallow_errors=self.multirun,
            resume_run_id=store.saved_run_id(self.cfg),
            resume_file=self.out / store.RUN_ID_FILE,
            claim_dir=hc.sweep.dir if self.multirun else None,
            parent_id=self.parent_id,
            resumed_from_epoch=self.resumed,
            claimant=f"job {hc.job.num}" if self.multirun else "",
        )


def run_cell(cfg: DictConfig, train_fn: TrainFn, tasks: Ranks | None = None) -> float | None:
    """Train one cell unless MLflow already has it; return its main metric (for sweepers).

    Inside a multirun a failing cell is recorded FAILED and the sweep goes on; a single run raises.
    ``tasks``: this process's rank among the launcher's tasks of the job (:func:`job_ranks` when
    None); rank 0 runs the cell, the others train under its run (:func:`_follow`).
    """
    tasks = tasks or job_ranks()
    if not tasks.lead:
        client = store.client_for(cfg.tracking.uri)  # rank 0 found it reachable
        _hold(client, cfg)
        return _follow(cfg, client, tasks, train_fn)
    try:
        return _lead(cfg, train_fn, tasks)
    finally:
        tasks.announce(Path(cfg.paths.output_dir), None)  # nothing announced yet: nothing to train


def _hold(client, cfg: DictConfig) -> None:
    if cfg.get("weighting") is not None and cfg.weighting.get("of"):  # a held-fixed twin: its weights
        front.hold(client, cfg, dict(HydraConfig.get().runtime.choices).get("tasks", "custom"))


def _follow(cfg: DictConfig, client, tasks: Ranks, train_fn: TrainFn) -> None:
    """A rank > 0 of a job: train under the run rank 0 announces; no record, no status line (rank 0
    records the cell). Inside a multirun its failure is logged: the job's result is rank 0's."""
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    if multirun:
        quiet_console()
    run_id = tasks.wait(Path(cfg.paths.output_dir))
    if run_id is None:
        log.info("rank %d: rank 0 trains nothing in this job", tasks.rank)
        return None
    try:
        train_fn(cfg, run_id, client)
    except Exception as e:  # noqa: BLE001 - rank 0 records the cell FAILED
        if not multirun:
            raise
        log.error("rank %d of cell run %s failed: %s", tasks.rank, run_id, e)
    return None


def _lead(cfg: DictConfig, train_fn: TrainFn, tasks: Ranks) -> float | None:
    job = _Job.of(cfg)
    job.tasks = tasks
    watch = lifecycle.watch_launcher() if job.multirun else None
    old = {signal.SIGINT: signal.getsignal(signal.SIGINT)}
    old.update({s: signal.signal(s, _sigterm_as_interrupt) for s in INTERRUPTS})
    requeue = _requeue_signal()
    if requeue is not None:
        old[requeue] = signal.signal(requeue, _noting_requeue(signal.getsignal(requeue), job))
    if job.multirun:
        quiet_console()
    if watch is not None:
        watch.on_orphan = lambda: _close_orphan(job)
        watch.running = True
    interrupted = False
    try:
        # the sweep checked the store at its start: a cell that starts while it restarts waits for it
        job.client = store.connect(cfg, wait_s=300 if job.multirun else 0)
        _hold(job.client, cfg)
        with job.record() as record:
            return _train(job, record, train_fn)
    except (KeyboardInterrupt, SystemExit):
        job.status.update(status="KILLED", note="interrupted")
        interrupted = True
        raise
    finally:
        if watch is not None:
            watch.running = False
        for s, handler in old.items():
            signal.signal(s, handler)
        _end(job, watch, interrupted)


def _requeue_signal() -> int | None:
    """The signal SLURM sends a submitit job before its time limit or a preemption (``USR2``), when
    submitit handles it in this process (it requeues the job); else None."""
    try:
        from submitit import JobEnvironment
    except ImportError:
        return None
    try:
        signum = JobEnvironment._usr_sig()
    except RuntimeError:
        return None
    return signum if callable(signal.getsignal(signum)) else None


def _noting_requeue(handler, job: _Job):
    """submitit's handler, noting on ``job`` that it requeued the job: it then exits (SystemExit),
    and this start of the job is not the cell's end (:func:`_end` writes no status line: the
    requeued start resumes the cell and writes it). SIGTERM, which SLURM sends a job it requeues, is
    ignored from here on: it would cut the record of this start short."""

    def on_signal(signum, frame):
        for s in INTERRUPTS:
            signal.signal(s, signal.SIG_IGN)
        try:
            handler(signum, frame)
        except SystemExit:
            job.requeued = True
            log.warning("SLURM requeued this job: its next start resumes the cell")
            raise

    return on_signal


def _train(job: _Job, record: tracking.CellRecord, train_fn: TrainFn) -> float | None:
    """Train the cell unless it is skipped; its line's status and scores."""
    job.parent_id = job.parent_id or record.parent_id
    job.status.update(name=record.cell.name, run_id=record.run_id)
    job.tasks.announce(job.out, None if record.skipped else record.run_id)
    if record.skipped:
        log.info("cell %s skipped: %s", record.cell.name, record.skipped)
        job.status.pop(runs.RESUMED_FROM_EPOCH, None)
        job.status.update(status="REUSED" if record.run_id else "SKIPPED", note=record.skipped)
        return None
    if record.retrained:  # a FINISHED run (or a resume point) of its config, of other code or data
        job.status["retrained"] = record.retrained
        if "resume point" in record.retrained:
            job.status.pop(runs.RESUMED_FROM_EPOCH, None)
    metrics = train_fn(job.cfg, record.run_id, job.client)
    poses = record.cell.pose_outputs
    job.status.update(status="FINISHED", heads=_head_summaries(job.out, metrics, poses))
    # the sweepers' objective: the first pose head's median SPEED
    return next((float(metrics[runs.test_key(c)]) for c in poses), None)


def _end(job: _Job, watch, interrupted: bool) -> None:
    """The job's status line; an orphaned job closes its sweep; a stopping worker ends its process."""
    if job.multirun and not job.requeued:
        hc = HydraConfig.get()
        job.status["wall_s"] = round(time.time() - job.t0, 1)
        _write_status(status_file(hc.sweep.dir, job.parent_id, hc.job.num), job.status, job.client)
    if watch is not None and watch.orphaned:
        _close_orphan(job)
    if interrupted and lifecycle.in_worker():
        # A job process of a stopping sweep: its cell is recorded, nothing more runs here.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)


def _close_orphan(job: _Job) -> None:
    """The launching process died without closing the sweep: mark this job's cell (when it is still
    RUNNING) and the parent run KILLED."""
    try:
        client = job.client or store.client_for(job.cfg.tracking.uri)  # died before the job connected
        for run_id in (job.status.get("run_id"), job.parent_id):
            if run_id and client.get_run(run_id).info.status == "RUNNING":
                client.set_tag(run_id, runs.ERROR, "the sweep's launching process died")
                client.set_terminated(run_id, "KILLED")
    except Exception as e:  # noqa: BLE001 - the job ends either way
        log.error("could not record the orphaned sweep KILLED: %s", e)


def _write_status(path: Path, status: runs.StatusLine, client) -> None:
    """The cell's line for the sweep console; a failure to write it is logged, never raised (it would
    replace the cell's own error, or end the sweep)."""
    try:
        if status["status"] == "FAILED":
            status["note"] = cell_error(client, status.get("run_id"))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(status, default=str))
    except Exception as e:  # noqa: BLE001
        log.error("could not write the cell status file %s: %s", path, e)


_CHATTY = {"lightning", "pytorch_lightning", "lightning_fabric", "torchmetrics", "huggingface_hub"}


def quiet_console() -> None:
    """Send libraries' notices and Python warnings through the job's logging config (Hydra's
    ``job_logging``: in a sweep, the cell's log file), not straight to the console.

    Lightning attaches its own console handler, with propagation off, when it is imported before
    logging is configured (as it is here); undo that so its lines reach the job's handlers.
    """
    for name, lg in list(logging.root.manager.loggerDict.items()):
        if isinstance(lg, logging.Logger) and name.split(".")[0] in _CHATTY:
            for h in list(lg.handlers):
                lg.removeHandler(h)
            lg.propagate = True
    logging.captureWarnings(True)
    warnings.simplefilter("default")


def _head_summaries(out: Path, metrics: dict[str, float], heads: list[str]) -> dict[str, list[float]]:
    """{head: [median, lo, hi]} of each pose output (``H`` or ``lightbox/H``): the median SPEED and
    its bootstrap interval."""
    from mtlpose.sweep.report.stats import bootstrap_median

    rows = out / runs.PER_IMAGE
    scores = runs.read_rows(rows) if rows.is_file() else {}
    summary = {}
    for head in heads:
        key = runs.test_key(head)
        if key in metrics:
            col = runs.per_image_column(head)
            ci = bootstrap_median(scores[col].dropna().to_numpy()) if col in scores else (metrics[key],) * 3
            summary[head] = [round(float(v), 4) for v in ci]
    return summary


def cell_error(client, run_id: str | None) -> str:
    """The error tag of a cell's run (what the console prints for a FAILED cell)."""
    if not run_id:
        return ""
    try:
        return client.get_run(run_id).data.tags.get(runs.ERROR, "")[:200]
    except Exception:  # noqa: BLE001 - the status line must not fail the job
        return ""
