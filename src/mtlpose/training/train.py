"""One cell of the grid (a task configuration x a weighting strategy) trained and tested.

:func:`train` is the recipe: build the data, tasks, network and strategy from the config, fit
(validating every ``trainer.check_val_every_n_epoch`` epochs: every one by default, every third in the
quick profile), test. Every component is a ``_target_`` in ``conf/``: the network
(``model``), the optimiser (``model.optim.optimizer``), the logger (``tracking.logger``) and the
callbacks that record the run (``callbacks``: reference scores, parameters, epoch curve, test
outputs and artifacts, timings, checkpoints). The sweep layer drives it: ``mtlpose-train``
(:mod:`mtlpose.sweep.app`) opens the MLflow run of the cell around it (:mod:`mtlpose.sweep.job`).
A run whose output folder holds ``checkpoints/last.ckpt`` resumes from it.
"""

from __future__ import annotations

import logging
import pickle
import shutil
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from lightning.fabric.utilities.warnings import PossibleUserWarning
from omegaconf import DictConfig, OmegaConf

from mtlpose import runs
from mtlpose.data.datamodule import SpacecraftDataModule
from mtlpose.model.network import sync_batchnorm
from mtlpose.record import store
from mtlpose.training.callbacks import RunLogger
from mtlpose.training.guards import check_tasks, require_accelerator
from mtlpose.training.module import MTLModule, build_tasks

__all__ = [
    "UnsafeCheckpointError",
    "build",
    "for_ranks",
    "load_run",
    "load_weights",
    "per_rank_batch",
    "train",
    "world_size_of",
]

log = logging.getLogger(__name__)


def build(cfg: DictConfig) -> tuple[MTLModule, SpacecraftDataModule]:
    """The training module and the data module of a config (tasks checked against the data first)."""
    dm = instantiate(cfg.data)
    info = dm.info()
    tasks = build_tasks(cfg.get("tasks") or {})
    check_tasks(tasks, info)
    for t in tasks:
        t.setup(info)
    dm.set_tasks(tasks)
    network = OmegaConf.masked_copy(cfg.model, [k for k in cfg.model if k != "optim"])
    net = instantiate(network, tasks=tasks, _convert_="all")
    optim = instantiate(cfg.model.optim, _convert_="all")
    weighting = instantiate(cfg.weighting)
    module = MTLModule(net=net, tasks=tasks, weighting=weighting, max_epochs=cfg.trainer.max_epochs, **optim)
    module.test_splits = dm.test_splits
    return module, dm


def load_run(run_dir: str | Path) -> tuple[MTLModule, SpacecraftDataModule]:
    """Rebuild a run from its saved config (``.hydra/config.yaml``) with its weights: a finished
    run's ``model/weights.pt`` (the run's MLflow artifact, or the run folder's copy when it logged
    none), or an unfinished run's resume checkpoint.

    Example (the qualitative figure of a run)::

        module, dm = load_run("outputs/runs/phbs-ew-s0/20260101-120000")
        dm.setup("test")
        prediction_figure(module, next(iter(dm.test_dataloader())), "fig.png")
    """
    run_dir = Path(run_dir)
    cfg = OmegaConf.load(run_dir / ".hydra" / "config.yaml")
    cfg.paths.output_dir = str(run_dir)
    module, dm = build(cfg)
    module.load_state_dict(load_weights(_weights_file(run_dir, cfg))["state_dict"])
    return module.eval(), dm


class UnsafeCheckpointError(ValueError):
    """A weights or checkpoint file holds objects other than tensors and plain values."""


def load_weights(path: str | Path, **kw) -> dict:
    """A weights or checkpoint file, loaded as data only (``weights_only``): a file that carries
    pickled objects (code that loading would run, e.g. from a shared server's artifact) is refused."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True, **kw)
    except pickle.UnpicklingError as e:
        raise UnsafeCheckpointError(
            f"{path} holds objects other than tensors and plain values, which loading would execute: "
            f"refused (torch.load weights_only). {str(e).splitlines()[0]}"
        ) from e


def _weights_file(run_dir: Path, cfg: DictConfig) -> Path:
    for local in (run_dir / runs.WEIGHTS, run_dir / runs.LAST_CHECKPOINT):
        if local.is_file():
            return local
    id_file = run_dir / store.RUN_ID_FILE
    if not id_file.is_file():
        raise FileNotFoundError(
            f"{run_dir} holds no weights ({runs.WEIGHTS}, {runs.LAST_CHECKPOINT}) and no run id"
        )
    run_id = id_file.read_text().strip()
    client = store.client_for(cfg.tracking.uri)
    return Path(
        client.download_artifacts(run_id, runs.WEIGHTS.as_posix(), tempfile.mkdtemp(prefix="mtlpose-"))
    )


def _on_gpu(trainer: Mapping) -> bool:
    return str(trainer.get("accelerator", "auto")) in ("gpu", "cuda", "auto") and torch.cuda.is_available()


def world_size_of(trainer: Mapping) -> int:
    """The training processes a trainer config starts: devices (a count, a list, ``-1``/``auto`` for
    every visible GPU; one CPU process for ``auto`` on a CPU) times ``num_nodes``."""
    devices, nodes = trainer.get("devices", "auto"), int(trainer.get("num_nodes") or 1)
    gpu = _on_gpu(trainer)
    if isinstance(devices, list | tuple):
        n = len(devices)
    elif isinstance(devices, str) and "," in devices:
        n = len([d for d in devices.split(",") if d.strip()])
    elif str(devices).lstrip("-").isdigit():
        n = int(devices)
        n = (torch.cuda.device_count() if gpu else 1) if n == -1 else n
    else:  # auto
        n = torch.cuda.device_count() if gpu else 1
    return max(n, 1) * nodes


def per_rank_batch(batch_size: int, world: int) -> int:
    """Each process's share of the global batch ``data.batch_size``; it must divide evenly."""
    if batch_size % world:
        raise ValueError(
            f"data.batch_size={batch_size} is the global batch and must divide among the {world} "
            f"training processes (trainer.devices x trainer.num_nodes): choose a batch size that is a "
            f"multiple of {world}, or another number of devices"
        )
    return batch_size // world


def for_ranks(module: MTLModule, dm: SpacecraftDataModule, trainer_args: dict) -> dict:
    """Make a built run train on the trainer's processes what one process trains; returns what it
    did (the run's ``world_size``, ``batch_per_rank``, ``sync_batchnorm`` params), {} for one process.

    ``data.batch_size`` is the global batch (Table 1's), split among the processes; on GPUs the batch
    norms are synchronised, so each normalises over the global batch as one device does, by timm's
    converter (Lightning's ``sync_batchnorm`` runs torch's, which drops the activation of timm's
    norm-and-activation layers: ``trainer_args["sync_batchnorm"]`` is turned off). torch has no CPU
    ``SyncBatchNorm``: CPU ranks normalise over their own shard.
    """
    world = world_size_of(trainer_args)
    if world == 1:
        return {}
    global_batch = dm.batch_size
    dm.batch_size = per_rank_batch(global_batch, world)
    sync = _on_gpu(trainer_args)
    if sync:
        module.net = sync_batchnorm(module.net)
    trainer_args["sync_batchnorm"] = False
    log.info("%d processes: %d images a rank, %d a step", world, dm.batch_size, global_batch)
    return {"world_size": world, "batch_per_rank": dm.batch_size, "sync_batchnorm": sync}


def _configure_torch(cfg: DictConfig) -> None:
    if cfg.get("torch_threads"):
        # torch's OpenMP threads spin at every op barrier: on a shared CPU, two threads can run far slower
        torch.set_num_threads(int(cfg.torch_threads))
    if "spawn" in str(cfg.trainer.get("strategy", "")):
        # Spawned ranks unpickle the module and data; the default file-descriptor sharing fails on
        # them ("unable to resize file"), file-system sharing does not.
        torch.multiprocessing.set_sharing_strategy("file_system")
    L.seed_everything(cfg.get("seed", 0), workers=True)


# Lightning's SLURM detection warns, in every trainer it builds on a machine with SLURM installed,
# that `srun` is on PATH but not used. The project's trainers never need it: a SLURM cell is started
# by srun (the slurm launcher), and a run outside a SLURM job step trains where it was started.
_SRUN_HINT = r"The `srun` command is available on your system but is not used"


def make_trainer(**kwargs) -> L.Trainer:
    """``lightning.Trainer(**kwargs)`` as the project builds its trainers: without the srun hint."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_SRUN_HINT, category=PossibleUserWarning)
        return L.Trainer(**kwargs)


def train(cfg: DictConfig, run_id: str | None = None, client=None) -> dict[str, float]:
    """Fit, validate and test one configuration; returns the test metrics (``test/<code>/<metric>``).

    ``run_id``: the MLflow run to log into (the sweep layer opens it with the cell's tags); None
    opens one here with the same tags (:func:`mtlpose.record.store.open_run`). ``client``: the
    caller's MLflow client of ``cfg.tracking.uri``, which the logger writes through; None connects.
    """
    require_accelerator(cfg.trainer)
    _configure_torch(cfg)
    module, dm = build(cfg)
    trainer_args = OmegaConf.to_container(cfg.trainer, resolve=True)
    spread = for_ranks(module, dm, trainer_args)
    last = Path(cfg.paths.output_dir) / runs.LAST_CHECKPOINT
    client = client or store.connect(cfg)
    logger = instantiate(cfg.tracking.logger, run_id=run_id or store.open_run(client, cfg), client=client)
    if isinstance(logger, RunLogger):  # a run opened by the caller: the caller records its end
        logger.records_failure = run_id is None
    if spread:
        logger.log_hyperparams(spread)
    callbacks = [instantiate(c) for c in cfg.callbacks.values() if c is not None]
    if cfg.get("stop_after"):  # the first share of the same schedule (the module keeps max_epochs)
        trainer_args["max_epochs"] = max(1, round(float(cfg.stop_after) * cfg.trainer.max_epochs))
    trainer = make_trainer(
        **trainer_args,
        logger=logger,
        callbacks=callbacks,
        default_root_dir=cfg.paths.output_dir,
    )
    if last.is_file():
        load_weights(last, mmap=True)  # refused with a clear error if it carries pickled objects
    trainer.fit(module, datamodule=dm, ckpt_path=str(last) if last.is_file() else None, weights_only=True)
    trainer.test(module, datamodule=dm, verbose=False)
    logger.finalize("success")
    # FINISHED: the weights are kept (callbacks.TestOutputs); the resume point is not needed again
    shutil.rmtree(last.parent, ignore_errors=True)
    return {k: float(v) for k, v in trainer.callback_metrics.items() if runs.is_test_key(k)}
