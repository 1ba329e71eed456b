"""MLflow bookkeeping of grid cells: identity, tags, parent runs, resume and failure records.

A *cell* is one (task configuration, weighting strategy, seed, profile). Its identity is the hash of
its resolved config without the keys that do not change results (paths, tracking, sweep); for a
single-task configuration the weighting is dropped too, since every strategy reduces to weight 1 —
so P and H train once per grid however many strategies the grid lists.

Runs: one parent per sweep launch (tag ``kind=sweep``, ``sweep_id``), one child per cell
(tags ``tasks``, ``weighting``, ``seed``, ``profile``, ``git_sha``, ``config_hash``, and
``task_meta``: each task's code, whether it produces a pose and its headline metric, from the task
objects, which is what the report reads). This module is the one source of run names and tags: the
sweep job and a standalone :func:`mtlpose.training.train.train` both open runs here. A relaunch
finds FINISHED runs by ``config_hash`` and records them in the new sweep as *reused* children
(``reused_from`` tag, final metrics copied) instead of training again.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import subprocess
import time
import traceback
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)

# keys that do not change results: where things go, how the run is recorded and named
VOLATILE_KEYS = ("paths", "tracking", "sweep", "callbacks", "run_name", "profile_note")
RUN_ID_FILE = "mlflow_run_id.txt"  # in the run's output folder, beside checkpoints/: resume logs there
SWEEP_KIND = "sweep"


class TrackingUnreachable(RuntimeError):
    """The tracking server does not answer: raised before any training starts."""


class TrackingRecordError(RuntimeError):
    """A single run trained but its end could not be recorded in the tracking store."""


def check_reachable(uri: str, timeout_s: float = 5.0) -> None:
    """Fail fast on a tracking URI that cannot work (an HTTP server that does not answer)."""
    if uri.startswith(("http://", "https://")):
        try:
            with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout_s) as r:
                if r.status != 200:
                    raise TrackingUnreachable(f"MLflow server {uri} answered /health with HTTP {r.status}")
        except (urllib.error.URLError, OSError) as e:
            raise TrackingUnreachable(
                f"MLflow tracking server {uri} cannot be reached ({e}). Start it, or unset "
                "MLFLOW_TRACKING_URI to use the local sqlite store."
            ) from e
    elif uri.startswith("sqlite:///"):
        Path(uri[len("sqlite:///") :]).parent.mkdir(parents=True, exist_ok=True)
    elif uri.startswith("file:") or "://" not in uri:
        raise TrackingUnreachable(
            f"tracking uri {uri!r} is a file store, which MLflow >= 3.13 rejects: "
            "use sqlite:///PATH/mlflow.db "
            "or an http:// server"
        )


def git_sha(root: str | Path) -> str:
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@dataclass(frozen=True)
class Cell:
    """The identity of one grid cell."""

    name: str
    tasks: str
    weighting: str
    seed: int
    profile: str
    single_task: bool
    config_hash: str
    task_meta: str = "{}"
    note: str = ""
    test_domains: str = ""  # comma-separated, when the test has named domains (SPEED+)
    stop_after: str = ""  # a check cell: the share of the schedule it trains (cfg.stop_after)

    def tags(self) -> dict[str, str]:
        tags = {
            "mlflow.runName": self.name,
            "tasks": self.tasks,
            "weighting": self.weighting,
            "seed": str(self.seed),
            "profile": self.profile,
            "single_task": str(self.single_task).lower(),
            "config_hash": self.config_hash,
            "task_meta": self.task_meta,
        }
        if self.note:  # a tag, not a param: params are cut at 250 characters
            tags["profile_note"] = self.note
        if self.test_domains:
            tags["test_domains"] = self.test_domains
        if self.stop_after:
            tags["stop_after"] = self.stop_after
        return tags


def data_domains(data_cfg) -> list[str]:
    """The named test domains of a ``cfg.data`` (``data.test`` a mapping), else []."""
    test = data_cfg.get("test") if data_cfg is not None else None
    return list(test) if isinstance(test, Mapping) else []


def split_domains(tag: str) -> list[str]:
    """The domains of a ``test_domains`` tag (comma-separated; "" or missing: none)."""
    return [d for d in (tag or "").split(",") if d]


def outputs(codes: Sequence[str], domains: Sequence[str] = ()) -> list[str]:
    """How a run names the test metrics of each task code: ``<code>`` (``test/<code>/...``), or with
    test domains ``<domain>/<code>`` (``test/<domain>/<code>/...``), the domains of one code side by side."""
    return [f"{d}/{c}" for c in codes for d in domains] if domains else list(codes)


def pose_outputs(meta: Mapping[str, Mapping], domains: Sequence[str] = ()) -> list[str]:
    """:func:`outputs` of the tasks that produce a pose."""
    return outputs([c for c, m in meta.items() if m.get("pose")], domains)


def prior_key(output: str, metric: str = "speed_median") -> str:
    """The label prior's metric for a pose output (``prior/<domain>/...`` for a domain's)."""
    domain = output.rpartition("/")[0]
    return f"prior/{domain}/{metric}" if domain else f"prior/{metric}"


def task_meta(tasks_cfg) -> dict[str, dict]:
    """{code: {name, pose, headline, higher_is_better}} of a ``cfg.tasks``, from the task objects."""
    from mtlpose.training.module import build_tasks

    return {
        t.code: {
            "name": t.name,
            "pose": t.produces_pose,
            "headline": t.headline,
            "higher_is_better": t.higher_is_better,
        }
        for t in build_tasks(tasks_cfg or {})
    }


def hydra_choices() -> dict[str, str]:
    """Hydra's runtime choices of the current app ({} outside one)."""
    from hydra.core.hydra_config import HydraConfig

    return dict(HydraConfig.get().runtime.choices) if HydraConfig.initialized() else {}


def cell_of(cfg: DictConfig, choices: dict[str, str] | None = None) -> Cell:
    """The cell a resolved job config describes (``choices``: Hydra's runtime choices)."""
    choices = hydra_choices() if choices is None else choices
    data = OmegaConf.to_container(cfg, resolve=True)
    for k in VOLATILE_KEYS:
        data.pop(k, None)
    single = len(cfg.tasks) == 1
    if single:
        data.pop("weighting", None)
    digest = hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return Cell(
        name=str(cfg.get("run_name") or "run"),
        tasks=choices.get("tasks", "custom"),
        weighting=choices.get("weighting", "custom"),
        seed=int(cfg.get("seed", 0)),
        profile=choices.get("experiment", "custom"),
        single_task=single,
        config_hash=digest,
        task_meta=json.dumps(task_meta(cfg.get("tasks"))),
        note=str(cfg.get("profile_note") or ""),
        test_domains=",".join(data_domains(cfg.get("data"))),
        stop_after=str(cfg.get("stop_after") or ""),
    )


def client_for(uri: str):
    """An MLflow client of ``uri``. A sqlite store is created and migrated under a file lock: jobs
    that start side by side on a new database would otherwise run its migrations at once (and fail
    with alembic or sqlalchemy errors)."""
    import fcntl

    import mlflow
    from mlflow.tracking import MlflowClient

    mlflow.set_tracking_uri(uri)
    if not uri.startswith("sqlite:///"):
        return MlflowClient(tracking_uri=uri)
    db = Path(uri[len("sqlite:///") :])
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        return MlflowClient(tracking_uri=uri)  # opens the store: creates and migrates a new one


def artifact_location(uri: str) -> str | None:
    """Artifacts of a sqlite store live beside the database (MLflow would use ./mlruns in the CWD)."""
    if uri.startswith("sqlite:///"):
        return (Path(uri[len("sqlite:///") :]).resolve().parent / "mlartifacts").as_uri()
    return None  # a server decides (--artifacts-destination / --default-artifact-root)


def experiment_id(client, name: str) -> str:
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    return client.create_experiment(name, artifact_location=artifact_location(client.tracking_uri))


def find_parent(client, exp_id: str, sweep_id: str) -> str | None:
    """The parent run of sweep ``sweep_id``: a launch relaunched into the same folder shares its id,
    so the newest RUNNING one, else the newest."""
    runs = client.search_runs(
        [exp_id],
        filter_string=f"tags.sweep_id = '{sweep_id}' and tags.kind = '{SWEEP_KIND}'",
        order_by=["attributes.start_time DESC"],
        max_results=50,
    )
    running = [r for r in runs if r.info.status == "RUNNING"]
    return (running or runs)[0].info.run_id if runs else None


def finished_runs(client, exp_id: str, config_hash: str):
    return client.search_runs(
        [exp_id],
        filter_string=f"tags.config_hash = '{config_hash}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
    )


def latest_parent(client, exp_id: str) -> str | None:
    runs = client.search_runs(
        [exp_id],
        filter_string=f"tags.kind = '{SWEEP_KIND}'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return runs[0].info.run_id if runs else None


def children(client, exp_id: str, parent_id: str):
    return client.search_runs(
        [exp_id], filter_string=f"tags.mlflow.parentRunId = '{parent_id}'", max_results=5000
    )


def claim(folder: Path, parent_id: str, config_hash: str) -> bool:
    """Claim a cell of one sweep (parent run) by creating a file atomically; False if it was claimed."""
    folder = folder / ".claims"
    folder.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(folder / f"{parent_id}-{config_hash}", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return True


def start_run(client, exp_id: str, cfg: DictConfig, tags: dict[str, str]) -> str:
    """Create a run, save its id in the output folder (for resume) and log the resolved config."""
    run_id = client.create_run(exp_id, tags=tags).info.run_id
    out = Path(cfg.paths.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / RUN_ID_FILE).write_text(run_id)
    client.log_text(run_id, OmegaConf.to_yaml(cfg, resolve=True), "config/config.yaml")
    return run_id


def saved_run_id(cfg: DictConfig) -> str | None:
    """The run of an interrupted training that resumes (a checkpoint and a run-id file), else None."""
    out = Path(cfg.paths.output_dir)
    file = out / RUN_ID_FILE
    if (out / "checkpoints" / "last.ckpt").is_file() and file.is_file():
        return file.read_text().strip() or None
    return None


def open_run(cfg: DictConfig) -> str:
    """The run of a training started outside a sweep job: the saved one when it resumes, else a new
    run with the cell's name and tags."""
    check_reachable(cfg.tracking.uri)
    client = client_for(cfg.tracking.uri)
    exp_id = experiment_id(client, cfg.tracking.experiment_name)
    saved = saved_run_id(cfg)
    if saved and _resumable(client, exp_id, saved):
        client.update_run(saved, status="RUNNING")
        return saved
    if saved:
        log.warning(
            "%s names run %s, which %s does not hold: a new run", RUN_ID_FILE, saved, cfg.tracking.uri
        )
    return start_run(client, exp_id, cfg, {**cell_of(cfg).tags(), "git_sha": git_sha(cfg.paths.root)})


@dataclass
class CellRun:
    """What :func:`cell_run` hands the job: the run to log into, or why nothing needs training."""

    run_id: str | None
    cell: Cell
    skipped: str | None = None  # None: train; otherwise the reason the cell needs no training
    parent_id: str | None = None  # the sweep's parent run


@contextmanager
def cell_run(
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
):
    """Open (or reuse) the MLflow run of one cell and record how it ends.

    Yields a :class:`CellRun`. When ``skipped`` is set the body must not train. An exception in the
    body marks the run FAILED with the error as tag ``error`` and ``error.txt``; with
    ``swallow_errors`` (inside a sweep) it is logged and not re-raised, so the sweep goes on. Ctrl-C or
    SIGTERM marks it KILLED and propagates. ``resume_run_id`` reopens the run of an interrupted
    training that resumes from its checkpoint, instead of starting a new one; a run this store lacks
    (the id was written under another tracking store, ``resume_file`` names where it came from) is
    warned about and replaced by a new run. Recording how the cell ended never raises in place of the
    cell's own error: a failure to record is logged.

    ``claim_dir`` (the sweep's folder): a cell first claims its config hash there, atomically, so that
    identical cells of one sweep (a single-task configuration under every strategy) train once even
    when a parallel launcher starts them at the same moment; the others are skipped.

    ``parent_id``: the sweep's parent run when the launching process names it (else the parent is
    found by ``sweep_id``). A cell of a sweep whose parent is no longer RUNNING (stopped) is skipped.
    A reused cell copies every metric and parameter of the run that trained it. A resumed run moves
    to this launch's parent and gets the tag ``resumed_from_epoch`` (``resumed_from_epoch``: the
    epoch its training goes on from, for a new run too).
    """
    uri = cfg.tracking.uri
    check_reachable(uri)
    client = client_for(uri)
    exp_id = experiment_id(client, cfg.tracking.experiment_name)
    cell = cell_of(cfg, choices)
    parent = parent_id or (find_parent(client, exp_id, sweep_id) if sweep_id else None)
    if sweep_id and parent is None:
        log.warning(
            "no parent run for sweep %s (launched without a sweep= grid?): a standalone run", sweep_id
        )
    tags = {**cell.tags(), "git_sha": git_sha(cfg.paths.root)}
    if parent:
        tags.update({"mlflow.parentRunId": parent, "sweep_id": sweep_id})

    if parent and client.get_run(parent).info.status != "RUNNING":
        yield CellRun(None, cell, skipped="the sweep was stopped", parent_id=parent)
        return
    if parent and claim_dir is not None and not claim(Path(claim_dir), parent, cell.config_hash):
        # A single-task cell under another strategy name: another job of this sweep trains it.
        yield CellRun(
            None, cell, skipped="the same cell runs in this sweep under another name", parent_id=parent
        )
        return
    done = finished_runs(client, exp_id, cell.config_hash)
    if parent and any(r.data.tags.get("mlflow.parentRunId") == parent for r in done):
        yield CellRun(None, cell, skipped="already run in this sweep", parent_id=parent)
        return
    if done:
        src = done[0]
        origin = src.data.tags.get("reused_from", src.info.run_id)  # always point at the run that trained
        run_id = reuse(client, exp_id, client.get_run(origin) if origin != src.info.run_id else src, tags)
        log.info("cell %s: finished before as run %s, reused", cell.name, origin)
        yield CellRun(run_id, cell, skipped=f"reused run {origin}", parent_id=parent)
        return

    if resume_run_id and not _resumable(client, exp_id, resume_run_id):
        log.warning(
            "%s names run %s, which tracking store %s (experiment %r) does not hold (written under "
            "another store?): the cell gets a new run; the training still resumes from its checkpoint",
            resume_file or "the resume run id",
            resume_run_id,
            uri,
            cfg.tracking.experiment_name,
        )
        resume_run_id = None
    if resume_run_id:
        client.update_run(resume_run_id, status="RUNNING")
        if "error" in client.get_run(resume_run_id).data.tags:
            client.delete_tag(resume_run_id, "error")
        if parent:  # this launch finishes it: it is this launch's cell (and in its report)
            client.set_tag(resume_run_id, "mlflow.parentRunId", parent)
            client.set_tag(resume_run_id, "sweep_id", sweep_id)
        run_id = resume_run_id
    else:
        run_id = start_run(client, exp_id, cfg, tags)
    if resumed_from_epoch is not None:
        client.set_tag(run_id, "resumed_from_epoch", str(resumed_from_epoch))
    try:
        yield CellRun(run_id, cell, parent_id=parent)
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
            raise TrackingRecordError(f"run {run_id} trained but could not be marked FINISHED in {uri}")


def reuse(client, exp_id: str, origin, tags: dict[str, str]) -> str:
    """A FINISHED run recording ``origin`` (the run that trained, an MLflow ``Run``) as this cell:
    tag ``reused_from``, every final metric and every parameter of the original (the report reads
    test scores, references, strategy weights, steps and times from the cell's own run)."""
    from mlflow.entities import Metric, Param

    run_id = client.create_run(exp_id, tags={**tags, "reused_from": origin.info.run_id}).info.run_id
    now = int(time.time() * 1000)
    metrics = [Metric(k, v, now, 0) for k, v in origin.data.metrics.items()]
    params = [Param(k, v) for k, v in origin.data.params.items()]
    for i in range(0, len(metrics), 1000):  # MLflow's limits per batch
        client.log_batch(run_id, metrics=metrics[i : i + 1000])
    for i in range(0, len(params), 100):
        client.log_batch(run_id, params=params[i : i + 100])
    if "resumed_from_epoch" in origin.data.tags:
        client.set_tag(run_id, "resumed_from_epoch", origin.data.tags["resumed_from_epoch"])
    client.set_terminated(run_id, "FINISHED")
    return run_id


def _resumable(client, exp_id: str, run_id: str) -> bool:
    """The run exists in this store, in this experiment, and is not deleted."""
    from mlflow.exceptions import MlflowException

    try:
        info = client.get_run(run_id).info
    except MlflowException:
        return False
    return info.experiment_id == exp_id and info.lifecycle_stage != "deleted"


def _record_end(client, run_id: str, status: str, error: str | None = None, trace: str | None = None) -> bool:
    """Mark a run ended (with its error tag and trace); log, never raise, when the store refuses.

    Returns whether the status was recorded.
    """
    try:
        if error is not None:
            client.set_tag(run_id, "error", error[:4000])
        if trace is not None:
            client.log_text(run_id, trace, "error.txt")
    except Exception as e:  # noqa: BLE001 - the cell's own error must be what propagates
        log.error("could not record the error of run %s in %s: %s", run_id, client.tracking_uri, e)
    try:
        client.set_terminated(run_id, status)
        return True
    except Exception as e:  # noqa: BLE001
        log.error("could not mark run %s %s in %s: %s", run_id, status, client.tracking_uri, e)
        return False
