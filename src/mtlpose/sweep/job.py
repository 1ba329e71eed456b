"""One grid cell as a Hydra job: the tracking run around the training, resume, failure records."""

from __future__ import annotations

import json
import logging
import os
import signal
import time
import warnings
from collections.abc import Callable
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from mtlpose.sweep import tracking
from mtlpose.sweep.callbacks import SWEEP_ENV, refuse_subprocess_ddp, sweep_id_of
from mtlpose.sweep.console import CELLS_DIR

log = logging.getLogger(__name__)

TrainFn = Callable[[DictConfig, str], dict[str, float]]


def _sigterm_as_interrupt(signum, frame):  # SLURM preemption, `kill`: record KILLED like Ctrl-C
    raise KeyboardInterrupt(f"signal {signum}")


def run_cell(cfg: DictConfig, train_fn: TrainFn) -> float | None:
    """Train one cell unless MLflow already has it; return its main metric (for sweepers).

    Inside a multirun a failing cell is recorded FAILED and the sweep goes on; a single run raises.
    """
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    sweep_id = None
    if multirun:
        refuse_subprocess_ddp(cfg.trainer, str(hc.launcher.get("_target_", "")))
        sweep_id = sweep_id_of(hc.sweep.dir)
        # Launchers that recompose the config in a worker may see another ${now:} than the parent did.
        sweep_id = os.environ.get(SWEEP_ENV, sweep_id)
    choices = dict(hc.runtime.choices)
    out = Path(cfg.paths.output_dir)
    resume_run_id = tracking.saved_run_id(cfg)
    old = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    if multirun:
        quiet_console()
    # hydra.job.num is set in a multirun only (a single run leaves it missing)
    t0, status = time.time(), {"job": int(hc.job.num) if multirun else 0, "status": "FAILED"}
    try:
        with tracking.cell_run(
            cfg,
            choices,
            sweep_id,
            swallow_errors=multirun,
            resume_run_id=resume_run_id,
            resume_file=out / tracking.RUN_ID_FILE,
            claim_dir=hc.sweep.dir if multirun else None,
        ) as cell:
            status.update(name=cell.cell.name, run_id=cell.run_id)
            if cell.skipped:
                log.info("cell %s skipped: %s", cell.cell.name, cell.skipped)
                status.update(status="REUSED" if cell.run_id else "SKIPPED", note=cell.skipped)
                return None
            metrics = train_fn(cfg, cell.run_id)
            domains = tracking.split_domains(cell.cell.test_domains)
            poses = tracking.pose_outputs(json.loads(cell.cell.task_meta), domains)
            status.update(status="FINISHED", heads=_head_summaries(out, metrics, poses))
            # the sweepers' objective: the first pose head's median SPEED
            return next((float(metrics[f"test/{c}/speed_median"]) for c in poses), None)
    finally:
        signal.signal(signal.SIGTERM, old)
        if multirun:
            status["wall_s"] = round(time.time() - t0, 1)
            _write_status(Path(hc.sweep.dir) / CELLS_DIR / f"{hc.job.num}.json", status, cfg)


def _write_status(path: Path, status: dict, cfg: DictConfig) -> None:
    """The cell's line for the sweep console; a failure to write it is logged, never raised (it would
    replace the cell's own error, or end the sweep)."""
    try:
        if status["status"] == "FAILED":
            status["note"] = cell_error(status.get("run_id"), cfg)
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
    from mtlpose.sweep.stats import bootstrap_median
    from mtlpose.training.module import read_rows

    rows = out / "test_per_image.csv"
    scores = read_rows(rows) if rows.is_file() else {}
    summary = {}
    for head in heads:
        key = f"test/{head}/speed_median"
        if key in metrics:
            col = f"{head}/speed"
            ci = bootstrap_median(scores[col].dropna().to_numpy()) if col in scores else (metrics[key],) * 3
            summary[head] = [round(float(v), 4) for v in ci]
    return summary


def cell_error(run_id: str | None, cfg: DictConfig) -> str:
    """The error tag of a cell's run (what the console prints for a FAILED cell)."""
    if not run_id:
        return ""
    try:
        return tracking.client_for(cfg.tracking.uri).get_run(run_id).data.tags.get("error", "")[:200]
    except Exception:  # noqa: BLE001 - the status line must not fail the job
        return ""
