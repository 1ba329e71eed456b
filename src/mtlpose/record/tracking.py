"""The cells' runs: a sweep's parent runs, a cell's run (opened, reused or resumed) and how it ended.

Runs: one parent per sweep launch (tag ``kind=sweep``, ``sweep_id``), one child per cell with the
cell's tags (:class:`mtlpose.runs.Cell`, from :func:`mtlpose.record.identity.cell_of`). The store
itself (reachability, client, experiment) and the run of a training started on its own are
:mod:`mtlpose.record.store`'s; this module opens the run of a cell inside a sweep. A relaunch
finds FINISHED runs by ``config_hash`` and records them in the new sweep as *reused* children
(``reused_from`` tag, every metric and parameter copied) instead of training again.
"""

from __future__ import annotations

import logging
import os
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig

from mtlpose import runs
from mtlpose.record.identity import cell_of, git_sha
from mtlpose.record.store import (
    changed,
    experiment_id,
    resumable,
    reuse_policy,
    set_aside,
    start_run,
)
from mtlpose.runs import SWEEP_KIND, Cell

__all__ = [
    "CellRecord",
    "TrackingRecordError",
    "cell_record",
    "children",
    "children_filter",
    "claim",
    "find_parent",
    "finished_runs",
    "latest_parent",
    "reuse",
]

log = logging.getLogger(__name__)


class TrackingRecordError(RuntimeError):
    """A single run trained but its end could not be recorded in the tracking store."""


def find_parent(client, exp_id: str, sweep_id: str) -> str | None:
    """The parent run of sweep ``sweep_id``: a launch relaunched into the same folder shares its id,
    so the newest RUNNING one, else the newest."""
    runs_ = client.search_runs(
        [exp_id],
        filter_string=f"tags.{runs.SWEEP_ID} = '{sweep_id}' and tags.{runs.KIND} = '{SWEEP_KIND}'",
        order_by=["attributes.start_time DESC"],
        max_results=50,
    )
    running = [r for r in runs_ if r.info.status == "RUNNING"]
    return (running or runs_)[0].info.run_id if runs_ else None


def finished_runs(client, exp_id: str, config_hash: str):
    return client.search_runs(
        [exp_id],
        filter_string=f"tags.{runs.CONFIG_HASH} = '{config_hash}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
    )


def latest_parent(client, exp_id: str) -> str | None:
    found = client.search_runs(
        [exp_id],
        filter_string=f"tags.{runs.KIND} = '{SWEEP_KIND}'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return found[0].info.run_id if found else None


def children_filter(parent_id: str) -> str:
    return f"tags.{runs.PARENT} = '{parent_id}'"


def children(client, exp_id: str, parent_id: str):
    return client.search_runs([exp_id], filter_string=children_filter(parent_id), max_results=5000)


def claim(folder: Path, parent_id: str, config_hash: str, claimant: str = "") -> bool:
    """Claim a cell of one sweep (parent run) by creating a file atomically; False if another job
    claimed it. ``claimant`` names the job (its number in the sweep): the same job started again (a
    SLURM requeue, a Ray task retry) finds its own claim and goes on, from its checkpoint."""
    folder = folder / ".claims"
    folder.mkdir(parents=True, exist_ok=True)
    file = folder / f"{parent_id}-{config_hash}"
    try:
        fd = os.open(file, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return bool(claimant) and _claimant(file) == claimant
    os.write(fd, claimant.encode())
    os.close(fd)
    return True


def _claimant(file: Path) -> str | None:
    """Who holds a claim; None while its writer has not written it yet (it creates, then writes)."""
    for _ in range(50):
        text = file.read_text()
        if text:
            return text
        time.sleep(0.01)
    return None


@dataclass
class CellRecord:
    """What :func:`cell_record` hands the job: the run to log into, or why nothing needs training."""

    run_id: str | None
    cell: Cell
    skipped: str | None = None  # None: train; otherwise the reason the cell needs no training
    parent_id: str | None = None  # the sweep's parent run
    retrained: str | None = None  # why it trains though its config FINISHED before (code/data changed)


@contextmanager
def cell_record(
    client,
    cfg: DictConfig,
    choices: dict[str, str],
    sweep_id: str | None,
    *,
    swallow_errors: bool,
    resume_run_id: str | None = None,
    resume_file: str | Path | None = None,
    claim_dir: str | Path | None = None,
    parent_id: str | None = None,
    resumed_from_epoch: int | None = None,
    claimant: str = "",
):
    """Open (or reuse) the MLflow run of one cell in ``client``'s store (the job's, opened by
    :func:`mtlpose.record.store.connect`) and record how it ends.

    Yields a :class:`CellRecord`. When ``skipped`` is set the body must not train (:func:`_not_trained`
    says when). An exception in the body marks the run FAILED, Ctrl-C or SIGTERM KILLED
    (:func:`_recording`; ``swallow_errors``: inside a sweep, a failure is logged and the sweep goes
    on). ``resume_run_id`` reopens the run of an interrupted training that resumes from its
    checkpoint (:func:`_open`; ``resume_file``: where the id came from). ``claim_dir``: the sweep's
    folder, where identical cells of one sweep claim their config hash so that one of them trains.
    ``parent_id``: the sweep's parent run when the launching process names it (else found by
    ``sweep_id``). ``resumed_from_epoch``: the epoch the training goes on from, tagged on the run.
    ``claimant``: the job claiming the cell (:func:`claim`).
    """
    exp_id = experiment_id(client, cfg.tracking.experiment_name)
    cell = cell_of(cfg, choices)
    parent = parent_id or (find_parent(client, exp_id, sweep_id) if sweep_id else None)
    if sweep_id and parent is None:
        log.warning(
            "no parent run for sweep %s (launched without a sweep= grid?): a standalone run", sweep_id
        )
    tags = {**cell.tags(), runs.GIT_SHA: git_sha(cfg.paths.root)}
    if parent:
        tags.update({runs.PARENT: parent, runs.SWEEP_ID: sweep_id})
    policy = reuse_policy(cfg)
    decision = _not_trained(
        client, exp_id, cell, parent, tags, claim_dir=claim_dir, claimant=claimant, policy=policy
    )
    if decision.skipped is not None:
        yield decision
        return
    if resume_run_id and policy == "same_code" and resumable(client, exp_id, resume_run_id):
        stale = changed(cell, client.get_run(resume_run_id))
        if stale:  # a checkpoint of other code or data: set aside, the cell trains from the start
            decision.retrained = f"{stale} since the resume point of run {resume_run_id}"
            log.warning("cell %s: %s: trained from the start", cell.name, decision.retrained)
            set_aside(Path(resume_file).parent if resume_file else Path(cfg.paths.output_dir))
            resume_run_id, resumed_from_epoch = None, None
    run_id = _open(client, exp_id, cfg, tags, resume_run_id, resume_file)
    if resumed_from_epoch is not None:
        client.set_tag(run_id, runs.RESUMED_FROM_EPOCH, str(resumed_from_epoch))
    with _recording(client, run_id, cell, swallow_errors):
        yield CellRecord(run_id, cell, parent_id=parent, retrained=decision.retrained)


def _not_trained(
    client, exp_id: str, cell: Cell, parent: str | None, tags, *, claim_dir, claimant: str, policy: str
) -> CellRecord:
    """Why the cell is not trained (``skipped``), or a CellRecord to train (``retrained`` says why a
    FINISHED run of its config is not reused): its sweep was stopped (the parent is not RUNNING), the
    same cell runs in this sweep under another name (a single-task configuration under every
    strategy: the first to claim it trains it), it ran in this sweep already, or it FINISHED before
    and ``policy`` allows reusing that run (then it is recorded as reused, every metric and parameter
    copied): ``same_code`` needs the same code and data hashes, ``config`` the config alone,
    ``never`` reuses nothing."""

    def skip(why: str, run_id: str | None = None) -> CellRecord:
        return CellRecord(run_id, cell, skipped=why, parent_id=parent)

    if parent and client.get_run(parent).info.status != "RUNNING":
        return skip("the sweep was stopped")
    if parent and claim_dir is not None and not claim(Path(claim_dir), parent, cell.config_hash, claimant):
        return skip("the same cell runs in this sweep under another name")
    done = finished_runs(client, exp_id, cell.config_hash)
    if parent and any(r.data.tags.get(runs.PARENT) == parent for r in done):
        return skip("already run in this sweep")
    train = CellRecord(None, cell, parent_id=parent)
    if not done or policy == "never":
        train.retrained = "reuse=never" if done else None
        return train
    src = done[0]
    if policy == "same_code":
        same = [r for r in done if changed(cell, r) is None]
        if not same:
            train.retrained = f"{changed(cell, src)} since run {src.info.run_id}"
            log.info("cell %s: %s: trained again", cell.name, train.retrained)
            return train
        src = same[0]
    origin = src.data.tags.get(runs.REUSED_FROM, src.info.run_id)  # always the run that trained
    run_id = reuse(client, exp_id, client.get_run(origin) if origin != src.info.run_id else src, tags)
    differs = changed(cell, src) if policy == "config" else None
    log.info(
        "cell %s: finished before as run %s, reused%s", cell.name, origin, f" ({differs})" if differs else ""
    )
    return skip(f"reused run {origin}" + (f" ({differs}; reuse=config)" if differs else ""), run_id)


def _open(client, exp_id: str, cfg: DictConfig, tags: dict[str, str], resume_run_id, resume_file) -> str:
    """A new run, or the run of an interrupted training that resumes: RUNNING again, its error
    cleared and moved to this launch's parent (this launch finishes it: it is in its report). A run
    this store lacks (the id was written under another store) is warned about and replaced."""
    if resume_run_id and not resumable(client, exp_id, resume_run_id):
        log.warning(
            "%s names run %s, which tracking store %s (experiment %r) does not hold (written under "
            "another store?): the cell gets a new run; the training still resumes from its checkpoint",
            resume_file or "the resume run id",
            resume_run_id,
            cfg.tracking.uri,
            cfg.tracking.experiment_name,
        )
        resume_run_id = None
    if not resume_run_id:
        return start_run(client, exp_id, cfg, tags)
    client.update_run(resume_run_id, status="RUNNING")
    if runs.ERROR in client.get_run(resume_run_id).data.tags:
        client.delete_tag(resume_run_id, runs.ERROR)
    if runs.PARENT in tags:
        client.set_tag(resume_run_id, runs.PARENT, tags[runs.PARENT])
        client.set_tag(resume_run_id, runs.SWEEP_ID, tags[runs.SWEEP_ID])
    return resume_run_id


@contextmanager
def _recording(client, run_id: str, cell: Cell, swallow_errors: bool):
    """Record how the body ends: FINISHED, FAILED (the error as tag ``error`` and ``error.txt``;
    re-raised unless ``swallow_errors``) or KILLED (an interrupt, always re-raised). Recording never
    raises in place of the cell's own error: a failure to record is logged."""
    try:
        yield
    except (KeyboardInterrupt, SystemExit):
        _record_end(client, run_id, "KILLED", error="interrupted")
        raise
    except Exception as e:  # noqa: BLE001 - any failure of a cell is recorded, the sweep goes on
        _record_end(client, run_id, "FAILED", error=f"{type(e).__name__}: {e}", trace=traceback.format_exc())
        log.error("cell %s FAILED: %s", cell.name, e)
        if not swallow_errors:
            raise
    else:
        if not _record_end(client, run_id, "FINISHED") and not swallow_errors:
            raise TrackingRecordError(
                f"run {run_id} trained but could not be marked FINISHED in {client.tracking_uri}"
            )


def reuse(client, exp_id: str, origin, tags: dict[str, str]) -> str:
    """A FINISHED run recording ``origin`` (the run that trained, an MLflow ``Run``) as this cell:
    tag ``reused_from``, every final metric and every parameter of the original (the report reads
    test scores, references, strategy weights, steps and times from the cell's own run)."""
    from mlflow.entities import Metric, Param

    # the code and data that trained it, not this launch's (reuse=config may reuse other code's run)
    trained = {k: origin.data.tags[k] for k in (runs.CODE_HASH, runs.DATA_HASH) if k in origin.data.tags}
    run_id = client.create_run(
        exp_id, tags={**tags, **trained, runs.REUSED_FROM: origin.info.run_id}
    ).info.run_id
    now = int(time.time() * 1000)
    metrics = [Metric(k, v, now, 0) for k, v in origin.data.metrics.items()]
    params = [Param(k, v) for k, v in origin.data.params.items()]
    for i in range(0, len(metrics), 1000):  # MLflow's limits per batch
        client.log_batch(run_id, metrics=metrics[i : i + 1000])
    for i in range(0, len(params), 100):
        client.log_batch(run_id, params=params[i : i + 100])
    if runs.RESUMED_FROM_EPOCH in origin.data.tags:
        client.set_tag(run_id, runs.RESUMED_FROM_EPOCH, origin.data.tags[runs.RESUMED_FROM_EPOCH])
    client.set_terminated(run_id, "FINISHED")
    return run_id


def _record_end(client, run_id: str, status: str, error: str | None = None, trace: str | None = None) -> bool:
    """Mark a run ended (with its error tag and trace); log, never raise, when the store refuses.

    Returns whether the status was recorded.
    """
    try:
        if error is not None:
            client.set_tag(run_id, runs.ERROR, error[:4000])
        if trace is not None:
            client.log_text(run_id, trace, runs.ERROR_ARTIFACT)
    except Exception as e:  # noqa: BLE001 - the cell's own error must be what propagates
        log.error("could not record the error of run %s in %s: %s", run_id, client.tracking_uri, e)
    try:
        client.set_terminated(run_id, status)
        return True
    except Exception as e:  # noqa: BLE001
        log.error("could not mark run %s %s in %s: %s", run_id, status, client.tracking_uri, e)
        return False
