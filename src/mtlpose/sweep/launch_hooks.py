"""The launch's hooks: the Hydra callback (:class:`SweepCallback`, ``hydra.callbacks.sweep``) that
brackets a multirun with an MLflow parent run and writes the report, and the checks of a launch's
config (Lightning's callbacks of a training run are :mod:`mtlpose.training.callbacks`).

It runs in the launching process, which under joblib/submitit/ray sees none of the jobs' results:
everything it reports is read back from MLflow.
"""

from __future__ import annotations

import atexit
import logging
import os
import signal
import sys
import threading
import time
import warnings
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from mtlpose import runs
from mtlpose.record import identity, store, tracking
from mtlpose.sweep import console, front, lifecycle, ranks, ray_check, report, slurm, ui

log = logging.getLogger(__name__)


def sweep_id_of(sweep_dir: str) -> str:
    return Path(sweep_dir).name


SUBPROCESS_DDP = ("ddp", "ddp_find_unused_parameters_true", "ddp_find_unused_parameters_false")


def refuse_subprocess_ddp(trainer_cfg, launcher_cfg) -> None:
    """Plain ``ddp`` re-executes ``sys.argv`` for each extra device, which inside a multirun relaunches
    the whole sweep. ``ddp_spawn``, and submitit's tasks (one process per device, started by the
    launcher: :mod:`mtlpose.sweep.ranks`) are safe."""
    strategy = str(trainer_cfg.get("strategy", "auto"))
    target = str(launcher_cfg.get("_target_", "")).lower()
    tasks = int(launcher_cfg.get("tasks_per_node") or 1) if "submitit" in target else 1
    if strategy in SUBPROCESS_DDP and tasks == 1:
        raise ValueError(
            f"trainer.strategy={strategy} inside a multirun would re-execute the whole sweep for every "
            "extra device (Lightning re-runs sys.argv). Use trainer.strategy=ddp_spawn, or "
            "hydra/launcher=slurm with tasks_per_node = gpus_per_node = trainer.devices."
        )
    ranks.check_devices(trainer_cfg, launcher_cfg)


def refuse_file_store(uri: str, launcher_cfg) -> None:
    """The SLURM and Ray launchers run their jobs on other machines: a sqlite or file store
    (``sqlite:///...``, ``file:...``, a plain path) is a file on this one's disk, which they do not
    see, or on a shared folder, where sqlite's locking fails under jobs writing at once. Submitit's
    local executor (``hydra/launcher=submitit_local_test``) runs on this machine and keeps it."""
    target = str(launcher_cfg.get("_target_", "")).lower()
    if "submitit" in target and "slurm" in target:
        launcher = "SLURM"
    elif ray_check.is_ray(launcher_cfg):
        launcher = "Ray"
    else:
        return
    if "://" in uri and not uri.lower().startswith(("sqlite:", "file:")):
        return  # a tracking server (http://, https://) or a database server (postgresql://, mysql://)
    raise ValueError(
        f"tracking.uri={uri} is a file on this machine's disk (sqlite or a file store), and the "
        f"{launcher} launcher runs the jobs on other nodes. Use a tracking server: set "
        "MLFLOW_TRACKING_URI (or tracking.uri) to http://HOST:PORT of an mlflow server that every "
        "node reaches (docs/clusters.md, 'A shared tracking server'); hydra/launcher=local or "
        "local_parallel keep the local store."
    )


class SweepCallback(Callback):
    """``on_multirun_start``: parent run (fails fast if the tracking store or a Ray head is unreachable);
    ``on_multirun_end``: report from MLflow, logged to the parent, and a timing table.

    Args:
        front: this launch adds the fixed-weight front to the experiment's latest grid sweep
            (``sweeps/front.yaml``): its parent run is of kind ``front`` (so that the grid stays the
            experiment's latest sweep), every held-fixed twin's grid cell must be FINISHED before any
            job starts, and its report is the grid sweep's, which then includes the front.
    """

    def __init__(self, front: bool = False) -> None:
        self.front = front
        self.report_of: str | None = None  # the parent run whose report this launch rebuilds
        self.parent_id: str | None = None
        self.t0 = 0.0
        self.progress: console.Progress | None = None
        self.url = ""
        self._handlers: dict = {}  # the signal handlers this launch replaced
        self._stopping = False
        self._scheduled: str | None = None  # SLURM's submitit folder: jobs a stop cancels by scancel
        self.client = None  # the launch's MLflow client, opened at the start, used to its end

    def __getstate__(self) -> dict:
        # Launchers pickle the callbacks for their workers; the console and the client belong to
        # this process (a job opens its own)
        return {**self.__dict__, "progress": None, "_handlers": {}, "client": None}

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        """The sweep's setup. Hydra turns a callback's Exception into a warning and launches the
        jobs anyway (each then fails on its own, or waits in ray.init's retries): a setup that
        fails ends the launch here, before any job starts, with its error."""
        try:
            self._start(config)
        except SystemExit:
            raise
        except Exception as e:  # noqa: BLE001 - re-raised as the exit Hydra lets through
            known = isinstance(e, (ValueError, ray_check.RayUnreachable, store.TrackingUnreachable))
            what = str(e) if known else f"{type(e).__name__}: {e}"
            raise SystemExit(f"the sweep cannot start (no job was launched): {what}") from e

    def _start(self, config: DictConfig) -> None:
        # joblib's loky replaces a worker whose memory grew by 300 MB since its first job (its leak
        # check): a cell builds a network and its loaders, and the next cell starts in a fresh
        # worker, as it should. joblib warns of it as of a leak; the sweep's console says nothing.
        warnings.filterwarnings(
            "ignore", message="A worker stopped while some jobs were given", category=UserWarning
        )
        refuse_subprocess_ddp(config.trainer, config.hydra.launcher)
        uri = config.tracking.uri
        refuse_file_store(uri, config.hydra.launcher)
        ray_check.check_gpus(config.trainer, config.hydra.launcher)
        ray_check.check_ray_address(config.hydra.launcher)
        # a refusal or an answer (403, 401) is at once; a shared server busy with other sweeps' cells
        # may take seconds to answer, and is waited for before the launch calls it unreachable
        store.check_reachable(uri, timeout_s=30.0, experiment=config.tracking.experiment_name)
        ray_check.connect(config.hydra.launcher)  # the MLflow credentials reach the workers
        client = self.client = store.client_for(uri)
        exp_id = store.experiment_id(client, config.tracking.experiment_name)
        sweep_id = sweep_id_of(config.hydra.sweep.dir)
        jobs = console.grid_jobs(config.hydra.sweeper, list(config.hydra.overrides.task))
        front_of = self._front_of(client, exp_id, config, jobs) if self.front else None
        # Jobs find their parent by this id; launchers that start workers later inherit it.
        os.environ[runs.SWEEP_ENV] = sweep_id
        grid = config.hydra.runtime.choices.get("sweep") or "custom"
        domains = identity.data_domains(config.get("data"))
        run = client.create_run(
            exp_id,
            tags={
                runs.KIND: runs.FRONT_KIND if front_of else runs.SWEEP_KIND,
                **({runs.FRONT_OF: front_of} if front_of else {}),
                runs.SWEEP_ID: sweep_id,
                runs.GRID: grid,
                runs.RUN_NAME: f"sweep-{grid}-{sweep_id}",
                runs.GIT_SHA: identity.git_sha(config.paths.root),
                runs.SWEEP_DIR: str(config.hydra.sweep.dir),
                # the grid's order (the report keeps it), command-line values first
                **{runs.grid_tag(k): grid_values(config, k) for k in (runs.TASKS, runs.WEIGHTING)},
                **({runs.TEST_DOMAINS: ",".join(domains)} if domains else {}),
            },
        )
        self.parent_id = run.info.run_id
        self.report_of = front_of or self.parent_id
        self.t0 = time.time()
        if slurm.is_slurm(config.hydra.launcher):
            self._scheduled = str(config.hydra.launcher.submitit_folder)
        # Ctrl-C ends the process without on_multirun_end: leave no parent RUNNING.
        atexit.register(self._close_interrupted, config.tracking.experiment_name)
        # Jobs write their status under this launch's parent and watch this process (lifecycle).
        os.environ[runs.PARENT_ENV] = self.parent_id
        os.environ[runs.LAUNCHER_ENV] = lifecycle.process_token()
        self._install_signal_handlers()
        jobs = len(jobs) or 1
        parallel = int(config.hydra.launcher.get("n_jobs") or 1)
        folders = ui.config_folders(config.hydra.runtime.config_sources)
        key = ui.share_view(client, exp_id, sweep_id, ui.known_heads(domains, folders))
        self.url = ui.view_url(ui.ui_base(uri), exp_id, key)
        print(
            f"sweep {grid} ({sweep_id}): {jobs} jobs, {parallel} at a time; single-task cells train once\n"
            f"  tracking  {uri}  experiment {config.tracking.experiment_name}, parent run {self.parent_id}\n"
            f"  outputs   {config.hydra.sweep.dir}  (each job's log: <job folder>/train.log)\n"
            f"  MLflow UI {self.url}",
            flush=True,
        )
        self.progress = console.Progress(
            config.hydra.sweep.dir, jobs, parallel, launch=self.parent_id
        ).start()

    @staticmethod
    def _front_of(client, exp_id: str, config: DictConfig, jobs) -> str:
        """The grid sweep a front launch adds to, once every cell its twins copy is there."""
        name = config.tracking.experiment_name
        parent = front.grid_parent(client, exp_id, name)
        lacking = front.missing(client, exp_id, parent, front.twin_jobs(jobs, int(config.get("seed", 0))))
        if lacking:
            raise ValueError(
                f"the fixed-weight front holds the weights of grid cells that the latest sweep of "
                f"experiment {name!r} (parent run {parent}) has not FINISHED: {', '.join(lacking)}; "
                "train them first (make sweep, or mtlpose-train -m sweep=quick with those tasks and "
                "strategies)"
            )
        os.environ[runs.FRONT_ENV] = parent  # the twins' jobs read their cells' weights there
        return parent

    def _install_signal_handlers(self) -> None:
        """SIGINT, SIGTERM and SIGHUP to this process stop the whole sweep (:meth:`_on_signal`)."""
        if threading.current_thread() is not threading.main_thread():
            return  # signal handlers can be set from the main thread only
        self._stopping = False
        for s in lifecycle.STOP_SIGNALS:
            self._handlers[s] = signal.signal(s, self._on_signal)

    def _restore_signal_handlers(self) -> None:
        for s, handler in self._handlers.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        self._handlers = {}

    def _on_signal(self, signum, frame) -> None:
        """Stop every process this launch started (a job records its cell KILLED on SIGTERM; what
        does not end within seconds is killed), then end this process as Ctrl-C does: the launcher
        starts nothing more and :meth:`_close_interrupted` records the rest KILLED."""
        if self._stopping:
            return  # stopping already
        self._stopping = True
        name = signal.Signals(signum).name
        print(f"sweep stopping ({name}): ending its jobs", file=sys.stderr, flush=True)
        self._cancel_scheduled()
        killed = lifecycle.stop_tree(grace_s=5.0)
        if killed:
            log.warning("killed %d processes that did not end on SIGTERM: %s", len(killed), killed)
        raise KeyboardInterrupt(name)

    def _cancel_scheduled(self) -> None:
        """SLURM's jobs run on other nodes and never see this process's signals or its end: cancel
        them through the scheduler (``scancel``) and wait until it lists none; each records its cell
        KILLED as it ends (:mod:`mtlpose.sweep.slurm`)."""
        folder, self._scheduled = self._scheduled, None
        if folder is None:
            return
        ids = slurm.job_ids(folder, self.t0)
        if ids:
            print(f"  cancelling SLURM jobs {', '.join(ids)} (scancel)", file=sys.stderr, flush=True)
            slurm.cancel(folder, self.t0)

    def _close_interrupted(self, exp_name: str) -> None:
        if self.parent_id is None:
            return
        if not self._stopping and threading.current_thread() is threading.main_thread():
            self._cancel_scheduled()  # an exit on an error: no job outlives the launch
            lifecycle.stop_tree(grace_s=5.0)
        self._restore_signal_handlers()
        client = self.client
        # A cell in a worker process (joblib, submitit) may not see the signal the launcher got.
        exp_id = store.experiment_id(client, exp_name)
        progress, self.progress = self.progress, None
        if progress is not None:
            progress.stop()
        # a job can have written its KILLED line while its run stayed RUNNING: one line a cell
        printed = {c.get("run_id") for c in progress.seen.values()} if progress is not None else set()
        for run in tracking.children(client, exp_id, self.parent_id):
            if run.info.status == "RUNNING":
                client.set_tag(run.info.run_id, runs.ERROR, "interrupted")
                client.set_terminated(run.info.run_id, "KILLED")
                if progress is not None and run.info.run_id not in printed:  # its job could not say so
                    progress.add(
                        {
                            "name": run.data.tags.get(runs.RUN_NAME),
                            "status": "KILLED",
                            "note": "interrupted",
                            "run_id": run.info.run_id,
                            "wall_s": time.time() - run.info.start_time / 1000,
                        }
                    )
        client.set_terminated(self.parent_id, "KILLED")
        self.parent_id = None
        if progress is not None:
            cells, failed, what = console.summary(progress.counts())
            print(
                f"sweep stopped after {console.duration(time.time() - self.t0)}: "
                f"{cells} cells, {failed} failed ({what}); the parent run and its unfinished cells "
                "are KILLED",
                flush=True,
            )

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        if self.parent_id is None:
            return
        self._restore_signal_handlers()
        counts = self.progress.stop() if self.progress else {}
        client = self.client
        exp_id = store.experiment_id(client, config.tracking.experiment_name)
        out = Path(config.hydra.sweep.dir) / runs.REPORT_DIR
        report.build(client, exp_id, self.report_of or self.parent_id, out)
        own = tracking.children(client, exp_id, self.parent_id)
        data_note = _data_changed(own)
        if data_note:
            client.set_tag(self.parent_id, runs.DATA_CHANGED, data_note)
        wall = time.time() - self.t0
        client.log_metric(self.parent_id, runs.SWEEP_WALL, wall)
        client.set_terminated(self.parent_id, "FINISHED")
        parent, self.parent_id = self.parent_id, None
        # the counts of the lines printed; MLflow's when they disagree (a job that wrote no status)
        cells, failed, what = console.summary(counts)
        n_bad = sum(r.info.status != "FINISHED" for r in own)
        differs = (len(own), n_bad) != (cells, failed)
        console.failed_cells(max(counts.get("FAILED", 0), n_bad))
        print(
            f"sweep done in {console.duration(wall)}: {cells} cells, {failed} failed ({what})"
            + (f"; MLflow holds {len(own)} cells of this launch, {n_bad} not FINISHED" if differs else "")
            + (f"\n  {data_note}" if data_note else "")
            + f"\n  report    {out / runs.REPORT_MD}  (also on the parent run {self.report_of or parent}, "
            "folder report/)" + f"\n  MLflow UI {ui_command(config.tracking.uri, self.url)}",
            flush=True,
        )


def _data_changed(cells) -> str:
    """One line when the sweep's cells trained on more than one version of a dataset (its label
    files changed under the running sweep), else ""."""
    from collections import Counter

    seen = Counter(r.data.tags.get(runs.DATA_HASH) for r in cells if r.data.tags.get(runs.DATA_HASH))
    if len(seen) < 2:
        return ""
    each = ", ".join(f"{n} on {h}" for h, n in seen.most_common())
    return (
        f"the dataset changed during the sweep: its cells trained on {len(seen)} versions of it "
        f"(data_hash: {each}); a relaunch trains again those of the older versions"
    )


def grid_values(config: DictConfig, key: str) -> str:
    """The values a multirun sweeps ``key`` over, as written (``ew,rlw``): the command line's, else
    the sweeper's params; "" when it is not swept."""
    for o in config.hydra.overrides.task:
        if o.startswith(f"{key}="):
            return o.split("=", 1)[1]
    params = config.hydra.sweeper.get("params") or {}
    return str(params.get(key, ""))


def ui_command(uri: str, url: str) -> str:
    """How to open this sweep's runs in the MLflow UI."""
    if uri.startswith(("http://", "https://")):
        return url
    return f"{url}  (serve it first: make ui, or mlflow ui --backend-store-uri {uri} --port 5000)"
