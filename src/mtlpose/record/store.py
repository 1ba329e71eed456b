"""The MLflow store a training run logs into: reachable or refused before anything starts, the
process's one client of it (a new sqlite store created under a lock), the experiment, the reuse
policy, and the run of a training started on its own (a new run with the cell's tags, or the saved
one of a training that resumes).
The sweep (:mod:`mtlpose.record.tracking`) opens its cells' runs through the same functions.
Writes in a training's hot path run :func:`uninterrupted`, so an interrupt lands between them.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from mtlpose import runs
from mtlpose.record.identity import cell_of, git_sha
from mtlpose.runs import GIT_SHA, RUN_ID_FILE

__all__ = [
    "HTTP_RETRIES",
    "RUN_ID_FILE",
    "TrackingUnreachable",
    "artifact_location",
    "check_reachable",
    "client_for",
    "connect",
    "experiment_id",
    "open_run",
    "REUSE_POLICIES",
    "reuse_policy",
    "resumable",
    "saved_run_id",
    "set_aside",
    "changed",
    "start_run",
    "uninterrupted",
    "writing",
]

log = logging.getLogger(__name__)

_writes = {"depth": 0, "pending": None}  # the main thread's write in progress, an interrupt it holds


@contextlib.contextmanager
def uninterrupted():
    """A store write an interrupt must not cut: a signal handler that asks :func:`writing` hands
    its interrupt here, raised when the write is done. A KeyboardInterrupt raised inside a sqlite
    write leaves the process's connection holding the database lock, and the job's own record of
    the interrupt then waits on that lock until the process is ended (its cell left RUNNING)."""
    _writes["depth"] += 1
    try:
        yield
    finally:
        _writes["depth"] -= 1
        if not _writes["depth"] and _writes["pending"] is not None:
            pending, _writes["pending"] = _writes["pending"], None
            pending()


def writing(then) -> bool:
    """Whether a write of :func:`uninterrupted` is in progress; if so, ``then()`` runs (raises) when
    it ends, and the caller must not interrupt now."""
    if not _writes["depth"]:
        return False
    _writes["pending"] = then
    return True


SQLITE = "sqlite:///"


class TrackingUnreachable(RuntimeError):
    """The tracking server does not answer: raised before any training starts."""


def _auth_header() -> dict[str, str]:
    """The credentials MLflow's client would send (its environment variables)."""
    import base64
    import os

    token = os.environ.get("MLFLOW_TRACKING_TOKEN")
    if token:
        return {"Authorization": f"Bearer {token}"}
    user, password = os.environ.get("MLFLOW_TRACKING_USERNAME"), os.environ.get("MLFLOW_TRACKING_PASSWORD")
    if user and password:
        return {"Authorization": "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode()}
    return {}


def _refusal(uri: str, code: int, body: str) -> str:
    """What to do about an HTTP refusal of the tracking API."""
    why = f"MLflow tracking server {uri} refuses the tracking API (HTTP {code}: {body[:200].strip()})"
    if code == 403 and "host" in body.lower():
        host = urllib.parse.urlsplit(uri).hostname
        return (
            f"{why}. The server accepts only the Host headers it allows: start it with "
            f"--allowed-hosts naming {host!r} (e.g. --allowed-hosts '{host},{host}:*'), "
            "or reach it by an address it allows"
        )
    if code in (401, 403):
        return (
            f"{why}. The server asks for credentials (mlflow server --app-name basic-auth): set "
            "MLFLOW_TRACKING_USERNAME and MLFLOW_TRACKING_PASSWORD (or MLFLOW_TRACKING_TOKEN) to a "
            "user allowed to write to the experiment"
        )
    return why


def check_reachable(
    uri: str, timeout_s: float = 5.0, experiment: str = "Default", wait_s: float = 0.0
) -> None:
    """Fail fast on a tracking URI that cannot work: an HTTP server that does not answer, or that
    refuses the tracking API (``/health`` is exempt from MLflow's host check and authentication, so
    this asks for the experiment, as the sweep's first write does; not found is an answer).
    ``wait_s``: how long a server that does not answer is waited for (a cell that starts while the
    sweep's server restarts); a refusal fails at once."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return _check(uri, timeout_s, experiment)
        except TrackingUnreachable as e:
            if "cannot be reached" not in str(e) or time.monotonic() >= deadline:
                raise
            log.warning("%s; retrying", e)
            time.sleep(min(5.0, max(deadline - time.monotonic(), 0.0)))


def _check(uri: str, timeout_s: float, experiment: str) -> None:
    if uri.startswith(("http://", "https://")):
        query = urllib.parse.urlencode({"experiment_name": experiment})
        url = f"{uri.rstrip('/')}/api/2.0/mlflow/experiments/get-by-name?{query}"
        request = urllib.request.Request(url, headers=_auth_header())
        try:
            with urllib.request.urlopen(request, timeout=timeout_s):
                return
        except urllib.error.HTTPError as e:
            body = e.read().decode(errors="replace")
            if e.code == 404 and "RESOURCE_DOES_NOT_EXIST" in body:
                return  # the API answered: the experiment is created on first use
            raise TrackingUnreachable(_refusal(uri, e.code, body)) from e
        except (urllib.error.URLError, OSError) as e:
            raise TrackingUnreachable(
                f"MLflow tracking server {uri} cannot be reached ({e}). Start it, or unset "
                "MLFLOW_TRACKING_URI to use the local sqlite store."
            ) from e
    elif uri.startswith(SQLITE):
        Path(uri[len(SQLITE) :]).parent.mkdir(parents=True, exist_ok=True)
    elif uri.startswith("file:") or "://" not in uri:
        raise TrackingUnreachable(
            f"tracking uri {uri!r} is a file store, which MLflow >= 3.13 rejects: "
            "use sqlite:///PATH/mlflow.db "
            "or an http:// server"
        )


# MLflow's HTTP retries, which carry a cell through a tracking server's restart or a network blip:
# urllib3 backs off 1, 2, 4 ... s (at most 120 s a wait, ~8 min in all) on refused connections and
# 429/5xx answers, then the write fails and the cell is FAILED naming the server. A value already
# in the environment is kept.
HTTP_RETRIES = {
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "10",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
    "MLFLOW_HTTP_REQUEST_BACKOFF_JITTER": "1",
    "MLFLOW_HTTP_REQUEST_TIMEOUT": "120",
}


_clients: dict[tuple[int, str], object] = {}  # (process, uri): the one client of each store


def client_for(uri: str):
    """This process's MLflow client of ``uri``: made at the first call, the same object after it
    (a new process, a fork's child too, makes its own). An entry point (a job, the launch, the
    report) asks once and hands it to whatever it calls; this module's functions and the sweep's
    take a client, never a URI.

    A new sqlite store is created and migrated where no other client can see it, then linked into
    place: jobs that start side by side, and any other MLflow client (the UI, a notebook) that opens
    the same new file, would otherwise run its migrations at once and fail with alembic errors. A
    store another client is migrating is waited for, not raced. A sqlite file removed since its
    client was made is created again, with a new client."""
    import mlflow

    mlflow.set_tracking_uri(uri)  # MLflow's fluent API (the report's run search) reads this
    key = (os.getpid(), uri)
    client = _clients.get(key)
    if client is None or (uri.startswith(SQLITE) and not Path(uri[len(SQLITE) :]).exists()):
        client = _clients[key] = _open_client(uri)
    return client


def connect(cfg: DictConfig, wait_s: float = 0.0):
    """The client of ``cfg.tracking.uri`` once the store answers (:func:`check_reachable`, which
    waits ``wait_s`` for a server that does not answer)."""
    check_reachable(cfg.tracking.uri, experiment=cfg.tracking.experiment_name, wait_s=wait_s)
    return client_for(cfg.tracking.uri)


def _open_client(uri: str):
    import fcntl

    from mlflow.tracking import MlflowClient

    if not uri.startswith(SQLITE):
        for k, v in HTTP_RETRIES.items():  # this process's requests, and its workers'
            os.environ.setdefault(k, v)
        return MlflowClient(tracking_uri=uri)
    db = Path(uri[len(SQLITE) :])
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # this project's processes, one at a time; released on close
        if not db.exists():
            _create_store(db)
        _wait_for_migration(db)
        return MlflowClient(tracking_uri=uri)


def _create_store(db: Path) -> None:
    """Create and migrate a sqlite store under a private name, then link it to ``db`` unless another
    client created ``db`` meanwhile (then that one's migration is waited for)."""
    from mlflow.tracking import MlflowClient

    # a name of its own every time: MLflow keeps a store for each URI it opened in a process, and a
    # second creation under a name it has seen would find that store's engine, not a migration
    private = db.with_name(f".{db.name}.new-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    # MLflow announces each new database's migration at INFO on the console; a new store is this
    # module's business, not the sweep's console's (warnings and errors still reach it)
    chatty = [logging.getLogger(n) for n in ("mlflow.store.db.utils", "alembic")]
    levels = [log_.level for log_ in chatty]
    for log_ in chatty:
        log_.setLevel(logging.WARNING)
    try:
        client = MlflowClient(tracking_uri=SQLITE + str(private))
        client.search_experiments(max_results=1)  # opening runs the migrations
        client._tracking_client.store.engine.dispose()
        os.link(private, db)  # atomic, and never over a file another client made
    except FileExistsError:
        pass
    finally:
        private.unlink(missing_ok=True)
        for log_, level in zip(chatty, levels, strict=True):
            log_.setLevel(level)


@functools.cache
def _schema_head() -> str | None:
    """MLflow's latest schema revision: the one revision of its migration scripts that no other
    script names as its ``down_revision``, read from their text. Alembic's own answer imports all
    of them (1.5 s, in every process that opens a store: a sweep's launch and each of its jobs);
    where the text does not give one head, it is asked."""
    import re

    import mlflow.store.db_migrations as migrations

    ids: dict[str, str | None] = {}
    for script in Path(migrations.__path__[0], "versions").glob("*.py"):
        text = script.read_text()
        rev = re.search(r'^revision\s*=\s*["\']([0-9a-f]+)["\']', text, re.M)
        down = re.search(r'^down_revision\s*=\s*(?:["\']([0-9a-f]+)["\']|None)', text, re.M)
        if rev and down:
            ids[rev.group(1)] = down.group(1)
    heads = set(ids) - set(ids.values())
    if len(heads) == 1:
        return heads.pop()
    try:
        from mlflow.store.db.utils import _get_latest_schema_revision

        return _get_latest_schema_revision()
    except Exception:  # noqa: BLE001 - a private MLflow helper: without it, open as MLflow would
        return None


def _wait_for_migration(db: Path, timeout_s: float = 120.0, quiet_s: float = 10.0) -> None:
    """Until the store's schema is MLflow's head, while another client is still changing it; a
    store left at an older schema (not changing for ``quiet_s``) is opened, and MLflow names the
    upgrade it needs."""
    import sqlite3

    head = _schema_head()
    if head is None:
        return
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)) as con:
                row = con.execute("SELECT version_num FROM alembic_version").fetchone()
        except sqlite3.Error:
            row = None  # not created yet, or locked by a migration
        if row is not None and row[0] == head:
            return
        if time.time() - db.stat().st_mtime > quiet_s:
            return
        time.sleep(0.2)


def artifact_location(uri: str) -> str | None:
    """Artifacts of a sqlite store live beside the database (MLflow would use ./mlruns in the CWD)."""
    if uri.startswith(SQLITE):
        return (Path(uri[len(SQLITE) :]).resolve().parent / "mlartifacts").as_uri()
    return None  # a server decides (--artifacts-destination / --default-artifact-root)


def experiment_id(client, name: str) -> str:
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    return client.create_experiment(name, artifact_location=artifact_location(client.tracking_uri))


def start_run(client, exp_id: str, cfg: DictConfig, tags: dict[str, str]) -> str:
    """Create a run, save its id in the output folder (for resume) and log the resolved config."""
    run_id = client.create_run(exp_id, tags=tags).info.run_id
    out = Path(cfg.paths.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / RUN_ID_FILE).write_text(run_id)
    client.log_text(run_id, OmegaConf.to_yaml(cfg, resolve=True), runs.CONFIG_ARTIFACT)
    return run_id


def saved_run_id(cfg: DictConfig) -> str | None:
    """The run of an interrupted training that resumes (a checkpoint and a run-id file), else None."""
    out = Path(cfg.paths.output_dir)
    file = out / RUN_ID_FILE
    if (out / runs.LAST_CHECKPOINT).is_file() and file.is_file():
        return file.read_text().strip() or None
    return None


def resumable(client, exp_id: str, run_id: str) -> bool:
    """The run exists in this store, in this experiment, and is not deleted."""
    from mlflow.exceptions import MlflowException

    try:
        info = client.get_run(run_id).info
    except MlflowException:
        return False
    return info.experiment_id == exp_id and info.lifecycle_stage != "deleted"


def changed(cell: runs.Cell, run) -> str | None:
    """What differs between the code and data of ``cell`` and those that trained ``run`` (an MLflow
    ``Run``): "code changed", "data changed", both, or None. A run recorded without a hash (before
    the hashes were kept) counts as changed."""
    what = [
        name
        for name, key, mine in (
            ("code", runs.CODE_HASH, cell.code_hash),
            ("data", runs.DATA_HASH, cell.data_hash),
        )
        if mine and run.data.tags.get(key) != mine
    ]
    return f"{' and '.join(what)} changed" if what else None


REUSE_POLICIES = ("same_code", "config", "never")


def reuse_policy(cfg: DictConfig) -> str:
    """``reuse.mode`` (conf/reuse/): what a relaunch may reuse (same_code without the group), read
    and checked here only."""
    mode = str((cfg.get("reuse") or {}).get("mode", "same_code"))
    if mode not in REUSE_POLICIES:
        raise ValueError(f"reuse.mode={mode!r}: use reuse= one of {', '.join(REUSE_POLICIES)}")
    return mode


def set_aside(out: Path) -> None:
    """Move a resume point of other code out of the way (kept, renamed: nothing is deleted)."""
    ckpts = out / runs.CHECKPOINTS_DIR
    if ckpts.is_dir():
        ckpts.rename(out / f"{runs.CHECKPOINTS_DIR}.other-code-{time.strftime('%Y%m%d-%H%M%S')}")


def open_run(client, cfg: DictConfig) -> str:
    """The run of a training started outside a sweep job: the saved one when it resumes, else a new
    run with the cell's name and tags."""
    exp_id = experiment_id(client, cfg.tracking.experiment_name)
    saved = saved_run_id(cfg)
    cell = cell_of(cfg)
    if saved and resumable(client, exp_id, saved):
        stale = changed(cell, client.get_run(saved))
        if stale is None or reuse_policy(cfg) == "config":
            client.update_run(saved, status="RUNNING")
            return saved
        log.warning("the resume point of run %s is of %s: trained from the start, in a new run", saved, stale)
        set_aside(Path(cfg.paths.output_dir))
        saved = None
    if saved:
        log.warning(
            "%s names run %s, which %s does not hold: a new run", RUN_ID_FILE, saved, cfg.tracking.uri
        )
    return start_run(client, exp_id, cfg, {**cell.tags(), GIT_SHA: git_sha(cfg.paths.root)})
