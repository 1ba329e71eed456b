"""Lightning callbacks of a training run: everything around the fit that a run records (and the
logger, :class:`RunLogger`).

Each is one ``conf/callbacks/default.yaml`` entry (``_target_``), so a run's bookkeeping is chosen
in the config, not in ``train()``: the reference scores (:class:`References`), the run's parameters
(:class:`RunParams`), the per-epoch curve (:class:`EpochCurve`), the test outputs and artifacts
(:class:`TestOutputs`) and the timings (:class:`Timings`). Every one writes on rank 0 only. (The
sweep's Hydra callback, around a whole launch, is ``mtlpose.sweep.launch_hooks``.)
"""

from __future__ import annotations

import csv
import json
import logging
import time
from collections.abc import Mapping
from pathlib import Path

import lightning as L
import torch
from lightning.fabric.utilities.apply_func import move_data_to_device
from lightning.pytorch.loggers import MLFlowLogger

from mtlpose import runs
from mtlpose.data.format import describe
from mtlpose.record.store import uninterrupted
from mtlpose.runs import WEIGHTS  # re-exported: where a finished run keeps its weights
from mtlpose.training.figures import prediction_figure
from mtlpose.training.prior import prior_metrics

__all__ = ["WEIGHTS", "EpochCurve", "References", "RunLogger", "RunParams", "TestOutputs", "Timings"]

log = logging.getLogger(__name__)


def _mlflow(trainer: L.Trainer):
    """(client, run id) of the trainer's MLflow logger, or (None, None) without one."""
    lg = trainer.logger
    if lg is None or not hasattr(lg, "run_id"):
        return None, None
    return lg.experiment, lg.run_id


def _recorded(trainer: L.Trainer, param: str | None = None, metric: str | None = None) -> bool:
    """Whether the run already holds ``param`` / ``metric``: a resumed training into the same run has
    them, one resumed into a new run (another store) has not, and records them again."""
    client, run_id = _mlflow(trainer)
    if client is None:
        return trainer.ckpt_path is not None
    data = client.get_run(run_id).data
    return (param is not None and param in data.params) or (metric is not None and metric in data.metrics)


class RunParams(L.Callback):
    """Log the run's curated parameters once per run: the config values named in
    ``params``, the dataset's description, the parameter counts and the backbone's weights.

    Args:
        params: name -> value, interpolated from the run's config in the yaml.
        data_root: the dataset folder (described by :func:`mtlpose.data.format.describe`).
    """

    def __init__(self, params: Mapping, data_root: str | Path) -> None:
        self.params, self.data_root = dict(params), Path(data_root)

    def on_fit_start(self, trainer, pl_module) -> None:
        if not trainer.is_global_zero or trainer.logger is None or _recorded(trainer, param=runs.TASKS):
            return
        net, tasks = pl_module.net, pl_module.tasks
        counts = net.param_counts({t.name: t.code for t in tasks})
        params = {
            **self.params,
            runs.TASKS: "".join(t.code for t in tasks),
            **describe(self.data_root),
            **{f"n_params/{k}": v for k, v in counts.items()},
            "n_params/inference": counts["backbone"] + sum(counts[t.code] for t in tasks if t.produces_pose),
            runs.PARAM_BACKBONE_WEIGHTS: net.backbone.weights,
        }
        trainer.logger.log_hyperparams(params)
        log.info("parameters %s", counts)


class References(L.Callback):
    """Score the references on each test set before training (once per run): the label prior
    (the image ignored; free, so always) and, with ``untrained``, the untrained network.

    Logged as ``prior/<metric>`` and ``untrained/<code>/<metric>`` at step 0 (with test domains,
    ``prior/<domain>/<metric>`` and ``untrained/<domain>/<code>/<metric>``) and written to
    ``prior.json`` / ``untrained.json`` in ``out_dir``.
    """

    def __init__(self, out_dir: str | Path, untrained: bool = False) -> None:
        self.out_dir, self.untrained = Path(out_dir), untrained

    def on_fit_start(self, trainer, pl_module) -> None:
        dm = trainer.datamodule
        prefixes = [runs.domain_prefix(s) for s in dm.test_splits]
        if not trainer.is_global_zero or _recorded(trainer, metric=runs.prior_key(prefixes[0])):
            return
        dm.setup("fit")
        dm.setup("test")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        kinds = (runs.PRIOR, runs.UNTRAINED) if self.untrained else (runs.PRIOR,)
        scores: dict[str, dict[str, float]] = {kind: {} for kind in kinds}
        train = dm.datasets["train"].records
        for split, pre, loader in zip(dm.test_splits, prefixes, dm.test_loaders(), strict=True):
            scores[runs.PRIOR].update(
                {pre + k: v for k, v in prior_metrics(train, dm.datasets[split].records).items()}
            )
            if self.untrained:
                scores[runs.UNTRAINED].update({pre + k: v for k, v in pl_module.evaluate(loader).items()})
        for kind, values in scores.items():
            (self.out_dir / f"{kind}.json").write_text(json.dumps(values, indent=1))
            if trainer.logger is not None:
                trainer.logger.log_metrics(
                    {runs.reference_key(kind, k): v for k, v in values.items()}, step=0
                )


class EpochCurve(L.Callback):
    """Append the epoch's logged scalars (train epoch means, validation summaries) to a CSV.

    One row per epoch, columns fixed by the first epoch; a resumed run appends to the same file.

    Args:
        path: CSV file (created with its parent folder).
        prefixes: logged keys kept, by prefix.
    """

    def __init__(
        self, path: str | Path, prefixes: tuple[str, ...] = ("val/", "train/loss_", "weight/")
    ) -> None:
        self.path = Path(path)
        self.prefixes = prefixes

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or not trainer.is_global_zero:
            return
        row = {"epoch": trainer.current_epoch}
        for k, v in sorted(trainer.callback_metrics.items()):
            if k.startswith(self.prefixes) and (
                not k.startswith(("train/", "weight/")) or k.endswith("_epoch")
            ):
                row[k] = float(v)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.is_file()
        if new:
            fields = list(row)
        else:
            with self.path.open() as f:
                fields = next(csv.reader(f))
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)


class TestOutputs(L.Callback):
    """After the test: the per-image CSV, ``metrics.json``, the steps trained, the qualitative figure
    of the first test batch, and all of them (and the epoch curve) as MLflow artifacts of the run.

    The network's weights (``model/weights.pt``: the module's ``state_dict``, no optimiser state)
    are kept once: with ``log_model`` as an artifact of the run (and not in the run folder), else in
    the run folder. :func:`mtlpose.training.train.load_run` reads them from either place.
    """

    def __init__(self, out_dir: str | Path, log_model: bool = True) -> None:
        self.out_dir, self.log_model = Path(out_dir), log_model

    def on_test_end(self, trainer, pl_module) -> None:
        if not trainer.is_global_zero:
            return
        out, dm = self.out_dir, trainer.datamodule
        rows = out / runs.PER_IMAGE
        runs.write_rows(rows, {s: (r, dm.datasets[s].records) for s, r in pl_module.test_rows.items()})
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if runs.is_test_key(k)}
        (out / runs.METRICS_FILE).write_text(json.dumps(metrics, indent=1, sort_keys=True))
        # the weights first: nothing after them (a figure, an artifact upload) may cost the training
        weights = out / WEIGHTS
        weights.parent.mkdir(parents=True, exist_ok=True)
        # on the CPU, a strategy's extra state (a dict) included: loadable without the training's device
        torch.save({"state_dict": move_data_to_device(pl_module.state_dict(), "cpu")}, weights)
        figure = self._figure(pl_module, dm, out / runs.FIGURES_DIR / runs.QUALITATIVE)
        client, run_id = _mlflow(trainer)
        if client is None:
            return
        for path, where in (
            (rows, runs.EVAL_DIR),
            (out / runs.METRICS_FILE, runs.EVAL_DIR),
            (out / runs.EPOCHS_FILE, runs.EVAL_DIR),
            (figure, runs.FIGURES_DIR),
        ):
            if path is not None and path.is_file():
                client.log_artifact(run_id, str(path), where)
        if self.log_model:
            client.log_artifact(run_id, str(weights), str(WEIGHTS.parent))
            weights.unlink()  # one copy: the run's artifact

    @staticmethod
    def _figure(pl_module, dm, path: Path) -> Path | None:
        """The qualitative figure of the first test batch; a failure is a warning in the run's log."""
        try:
            return prediction_figure(pl_module, next(iter(dm.test_loaders()[0])), path)
        except Exception as e:  # noqa: BLE001 - a figure is not worth the run
            log.warning(
                "the qualitative figure failed (%s: %s); the run goes on without it", type(e).__name__, e
            )
            return None


class Timings(L.Callback):
    """Wall seconds of the fit and of the test, logged as ``time/fit_s`` and ``time/test_s``, and the
    optimiser steps of the fit (``train/steps``)."""

    def __init__(self) -> None:
        self.start: dict[str, float] = {}

    def _end(self, trainer, stage: str) -> None:
        seconds = time.perf_counter() - self.start.pop(stage, time.perf_counter())
        log.info("%s: %.1f s", stage, seconds)
        if trainer.is_global_zero and trainer.logger is not None:
            trainer.logger.log_metrics({f"time/{stage}_s": seconds})

    def on_fit_start(self, trainer, pl_module) -> None:
        self.start["fit"] = time.perf_counter()

    def on_fit_end(self, trainer, pl_module) -> None:
        self._end(trainer, "fit")
        if trainer.is_global_zero and trainer.logger is not None:
            # here, not at the test: under ddp_spawn the test runs in new processes, at step 0
            trainer.logger.log_metrics({runs.STEPS: float(trainer.global_step)})

    def on_test_start(self, trainer, pl_module) -> None:
        self.start["test"] = time.perf_counter()

    def on_test_end(self, trainer, pl_module) -> None:
        self._end(trainer, "test")


class RunLogger(MLFlowLogger):
    """Lightning's MLflow logger that can leave a failed run's status to the layer that opened it.

    On an exception or an interrupt Lightning finalizes its loggers with ``"failed"`` before the
    exception reaches the caller, which marks the run FAILED first. A sweep job records its cell
    itself (KILLED for an interrupt, FAILED with the error), and a job stopped by SIGKILL after
    Lightning's mark but before its own would leave an interrupted cell FAILED. With
    ``records_failure`` off the run stays RUNNING until that record, or until the stopping sweep
    marks its RUNNING cells KILLED.
    """

    records_failure = True

    def __init__(self, *args, client=None, **kwargs) -> None:
        """``client``: the process's MLflow client of ``tracking_uri``, written through instead of
        the one Lightning's constructor makes."""
        super().__init__(*args, **kwargs)
        if client is not None:
            if client.tracking_uri != self._tracking_uri:
                raise ValueError(f"the client of {client.tracking_uri} logs to {self._tracking_uri}")
            self._mlflow_client = client

    def log_metrics(self, metrics, step=None) -> None:  # every step: an interrupt waits for the write
        with uninterrupted():
            super().log_metrics(metrics, step)

    def finalize(self, status: str = "success") -> None:
        if status == "failed" and not self.records_failure:
            return
        super().finalize(status)
