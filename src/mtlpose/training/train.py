"""``mtlpose-train``: one cell of the grid (a task configuration x a weighting strategy).

    mtlpose-train tasks=ph weighting=ew experiment=quick data.root=PATH

Builds data, tasks, network and strategy from the config, fits, validates every epoch, tests, and
tracks everything in MLflow (``tracking.uri``; default a local sqlite store). A run whose output
folder holds ``checkpoints/last.ckpt`` resumes from it, into the same MLflow run.
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

import hydra
import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import MLFlowLogger
from omegaconf import DictConfig, OmegaConf

from mtlpose.data.datamodule import SpacecraftDataModule
from mtlpose.data.format import describe
from mtlpose.model.network import build_network
from mtlpose.sweep.job import RUN_ID_FILE, run_cell
from mtlpose.training.callbacks import EpochCurve
from mtlpose.training.figures import prediction_figure
from mtlpose.training.guards import require_accelerator
from mtlpose.training.module import MTLModule, build_tasks
from mtlpose.training.prior import prior_metrics

__all__ = [
    "REPO",
    "TaskSetError",
    "build",
    "build_logger",
    "check_tasks",
    "load_run",
    "main",
    "run_name",
    "train",
]

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[3]
os.environ.setdefault("MTLPOSE_ROOT", str(REPO))


class TaskSetError(ValueError):
    """The chosen task configuration cannot run (empty, or it needs labels the dataset lacks)."""


def task_set_choices(conf_dir: Path = REPO / "conf") -> list[str]:
    """The task configurations, ``conf/tasks/*.yaml`` stems (e.g. ``p``, ``ph``, ``phbs``)."""
    return sorted(p.stem for p in (Path(conf_dir) / "tasks").glob("*.yaml"))


def check_tasks(tasks, info, conf_dir: Path = REPO / "conf") -> None:
    """Fail before training if the task set is empty or needs targets the dataset cannot build.

    Raises:
        TaskSetError: listing the valid configurations (those the dataset supports, if it is the data).
    """
    choices = task_set_choices(conf_dir)
    if not tasks:
        raise TaskSetError(f"no task selected: choose tasks=<configuration>, one of {' '.join(choices)}")
    provided = set(info.available_targets)
    lacking = {t.code: sorted(set(t.targets) - provided) for t in tasks}
    lacking = {c: m for c, m in lacking.items() if m}
    if lacking:
        ok = [c for c in choices if not set(c.upper()) & set(lacking)]
        what = "; ".join(f"{c} needs {', '.join(m)}" for c, m in lacking.items())
        raise TaskSetError(
            f"the dataset cannot build the targets these tasks need ({what}). "
            f"Configurations it supports: {' '.join(ok)} (all: {' '.join(choices)})"
        )


def run_name(cfg: DictConfig, tasks) -> str:
    """``<codes>-<strategy>[-s<seed>]``, e.g. ``ph-ew``: what ran, from the objects themselves."""
    strategy = str(cfg.weighting._target_).rsplit(".", 1)[-1].lower()
    name = f"{''.join(t.code for t in tasks).lower()}-{strategy}"
    return name if cfg.get("seed", 0) in (0, None) else f"{name}-s{cfg.seed}"


def build_logger(
    cfg: DictConfig, *, run_name: str, tags: dict[str, str], run_id: str | None = None
) -> MLFlowLogger:
    """Lightning's MLflow logger on ``cfg.tracking``.

    The URI is always passed explicitly: Lightning's default is a file store, which MLflow 3 rejects.
    """
    return MLFlowLogger(
        experiment_name=cfg.tracking.experiment_name,
        tracking_uri=cfg.tracking.uri,
        run_name=run_name,
        tags=tags,
        run_id=run_id,
    )


def _curated_params(cfg: DictConfig, tasks, strategy: str) -> dict:
    return {
        "tasks": "".join(t.code for t in tasks),
        "weighting": strategy,
        "seed": cfg.get("seed"),
        "image_size": cfg.image_size,
        "backbone": cfg.model.backbone.name,
        "pretrained": cfg.model.backbone.pretrained,
        "freeze": cfg.model.backbone.get("freeze", 0),
        "bifpn_width": cfg.model.neck.width,
        "bifpn_depth": cfg.model.neck.depth,
        "epochs": cfg.trainer.max_epochs,
        "batch_size": cfg.data.batch_size,
        "lr": cfg.model.optim.lr,
        "weight_decay": cfg.model.optim.weight_decay,
        "grad_clip": cfg.model.optim.grad_clip,
        "data_root": str(cfg.data.root),
        **describe(Path(cfg.data.root)),
        "precision": cfg.trainer.get("precision"),
    }


def build(cfg: DictConfig) -> tuple[MTLModule, SpacecraftDataModule]:
    """The data module and the training module of a config (tasks checked against the data first)."""
    dm = hydra.utils.instantiate(cfg.data)
    info = dm.info()
    tasks = build_tasks(cfg.get("tasks") or {})
    check_tasks(tasks, info)
    for t in tasks:
        t.setup(info)
        dm.request_targets(t.targets)
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    optim = model_cfg.pop("optim")
    net = build_network(tasks, **model_cfg)
    weighting = hydra.utils.instantiate(cfg.weighting)
    module = MTLModule(net=net, tasks=tasks, weighting=weighting, max_epochs=cfg.trainer.max_epochs, **optim)
    return module, dm


def load_run(run_dir: str | Path, checkpoint: str = "last.ckpt") -> tuple[MTLModule, SpacecraftDataModule]:
    """Rebuild a finished run from its saved config (``.hydra/config.yaml``) and load its checkpoint.

    Example (the qualitative figure of a run)::

        module, dm = load_run("outputs/runs/phbs-ew/20260101-120000")
        dm.setup("test")
        prediction_figure(module, next(iter(dm.test_dataloader())), "fig.png")
    """
    run_dir = Path(run_dir)
    cfg = OmegaConf.load(run_dir / ".hydra" / "config.yaml")
    cfg.paths.output_dir = str(run_dir)
    module, dm = build(cfg)
    state = torch.load(run_dir / "checkpoints" / checkpoint, map_location="cpu", weights_only=False)
    module.load_state_dict(state["state_dict"])
    return module.eval(), dm


def train(cfg: DictConfig, run_id: str | None = None) -> dict[str, float]:
    """Fit, validate and test one configuration; returns the test metrics (``test/<code>/<metric>``).

    ``run_id``: an MLflow run opened by the sweep layer (``mtlpose.sweep.job``) with the cell's tags;
    None opens one here. A resumed run keeps the run id saved next to its checkpoints.
    """
    clock = time.perf_counter()
    require_accelerator(cfg.trainer)
    if cfg.get("torch_threads"):
        # torch's OpenMP threads spin at every op barrier: on a shared CPU, two threads can run 10x slower
        torch.set_num_threads(int(cfg.torch_threads))
    if "spawn" in str(cfg.trainer.get("strategy", "")):
        # The spawned ranks unpickle the module and data; torch's default file-descriptor sharing
        # fails on them ("unable to resize file"), file-system sharing does not.
        torch.multiprocessing.set_sharing_strategy("file_system")
    L.seed_everything(cfg.get("seed", 0), workers=True)
    out_dir = Path(cfg.paths.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    module, dm = build(cfg)
    tasks, net = module.tasks, module.net

    ckpt_dir = out_dir / "checkpoints"
    last = ckpt_dir / "last.ckpt"
    resume = last.is_file()
    run_id_file = out_dir / RUN_ID_FILE
    if resume and run_id_file.is_file():
        run_id = run_id_file.read_text().strip()
    strategy = str(cfg.weighting._target_).rsplit(".", 1)[-1].lower()
    name = run_name(cfg, tasks)
    tags = {
        "tasks": "".join(t.code for t in tasks).lower(),
        "weighting": strategy,
        "profile": str(cfg.get("profile", "")),
        "seed": str(cfg.get("seed")),
    }
    logger = build_logger(cfg, run_name=name, tags=tags, run_id=run_id)
    run_id_file.write_text(logger.run_id)

    counts = net.param_counts({t.name: t.code for t in tasks})
    inference = counts["backbone"] + sum(counts[t.code] for t in tasks if t.produces_pose)
    if not resume:
        params = _curated_params(cfg, tasks, strategy)
        params.update({f"n_params/{k}": v for k, v in counts.items()})
        params["backbone_weights"] = net.backbone.weights
        params["n_params/inference"] = inference
        logger.log_hyperparams(params)
        if cfg.get("profile_note"):  # a tag: params are cut at 250 characters
            logger.experiment.set_tag(logger.run_id, "profile_note", str(cfg.profile_note))
        logger.experiment.log_text(logger.run_id, OmegaConf.to_yaml(cfg, resolve=True), "config/config.yaml")
    log.info("run %s (%s): parameters %s", name, logger.run_id, counts)

    trainer = L.Trainer(
        **OmegaConf.to_container(cfg.trainer, resolve=True),
        logger=logger,
        default_root_dir=str(out_dir),
        callbacks=[
            ModelCheckpoint(
                dirpath=str(ckpt_dir),
                filename="epoch{epoch:03d}",
                auto_insert_metric_name=False,
                save_last=True,
                save_top_k=1,
            ),
            EpochCurve(out_dir / "epochs.csv"),
        ],
    )
    if not resume:
        # Reference points on the same test set: the label prior (the image ignored; free, so every
        # run logs it) and, when asked, the untrained network.
        dm.setup("fit")
        dm.setup("test")
        prior = prior_metrics(dm.datasets["train"].records, dm.datasets["test"].records)
        logger.log_metrics({f"prior/{k}": v for k, v in prior.items()}, step=0)
        (out_dir / "prior.json").write_text(json.dumps(prior, indent=1))
        if cfg.get("eval_untrained"):
            base = module.evaluate(dm.test_dataloader())
            logger.log_metrics({f"untrained/{k}": v for k, v in base.items()}, step=0)
            (out_dir / "untrained.json").write_text(json.dumps(base, indent=1))
    t_setup = time.perf_counter() - clock
    trainer.fit(module, datamodule=dm, ckpt_path=str(last) if resume else None)
    t_fit = time.perf_counter() - clock - t_setup
    csv_path = out_dir / "test_per_image.csv"
    module.test_rows_path = csv_path  # written by rank 0 (under ddp_spawn a worker process)
    trainer.test(module, datamodule=dm, verbose=False)
    t_test = time.perf_counter() - clock - t_setup - t_fit

    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("test/")}
    logger.log_metrics({"train/steps": float(trainer.global_step)})
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1, sort_keys=True))
    client, rid = logger.experiment, logger.run_id
    dm.setup("test")  # under ddp_spawn only the workers set it up
    batch = next(iter(dm.test_dataloader()))
    figure = prediction_figure(module, batch, out_dir / "figures" / "qualitative.png")
    for path, where in (
        (csv_path, "eval"),
        (out_dir / "metrics.json", "eval"),
        (out_dir / "epochs.csv", "eval"),
        (figure, "figures"),
    ):
        if path.is_file():
            client.log_artifact(rid, str(path), where)
    if cfg.tracking.get("log_checkpoint") and last.exists():
        client.log_artifact(rid, str(last.resolve()), "checkpoints")
    logger.finalize("success")
    log.info(
        "timings: setup %.1f s, fit %.1f s, test %.1f s, tracking %.1f s",
        t_setup,
        t_fit,
        t_test,
        time.perf_counter() - clock - t_setup - t_fit - t_test,
    )
    return metrics


@hydra.main(config_path=str(REPO / "conf"), config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    return run_cell(cfg, train)


if __name__ == "__main__":
    main()
