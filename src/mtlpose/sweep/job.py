"""One grid cell as a Hydra job: the tracking run around the training, resume, failure records."""

from __future__ import annotations

import logging
import os
import signal
from collections.abc import Callable
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from mtlpose.sweep import tracking
from mtlpose.sweep.callbacks import SWEEP_ENV, refuse_subprocess_ddp, sweep_id_of

log = logging.getLogger(__name__)

TrainFn = Callable[[DictConfig, str], dict[str, float]]
RUN_ID_FILE = "mlflow_run_id.txt"  # written by training next to its checkpoints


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
    resume = out / RUN_ID_FILE if (out / "checkpoints" / "last.ckpt").is_file() else None
    resume_run_id = resume.read_text().strip() if resume and resume.is_file() else None
    old = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        with tracking.cell_run(
            cfg,
            choices,
            sweep_id,
            swallow_errors=multirun,
            resume_run_id=resume_run_id,
            claim_dir=hc.sweep.dir if multirun else None,
        ) as cell:
            if cell.skipped:
                log.info("cell %s skipped: %s", cell.cell.name, cell.skipped)
                return None
            metrics = train_fn(cfg, cell.run_id)
            for key in ("test/P/speed_median", "test/H/speed_median"):
                if key in metrics:
                    return float(metrics[key])
            return None
    finally:
        signal.signal(signal.SIGTERM, old)
