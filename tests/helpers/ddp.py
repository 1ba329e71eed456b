"""The real network trained by Lightning's DDP on CPU ranks, and by one process on the same global
batch: what the many-ranks test compares, for every task configuration and strategy.

Each run is built from the composed config exactly as a run is (:func:`mtlpose.training.train.build`,
then :func:`~mtlpose.training.train.for_ranks`, the multi-device path), on timm's tiny EfficientNet
(channels_last, the stem trainable) and the toy dataset, for a few steps. Three things differ from a
run, each so that one process and two ranks must agree to rounding:

* the batch norms run in eval mode: torch has no CPU ``SyncBatchNorm``, and a rank normalising over
  its half batch is not one process normalising over the whole (the GPU path synchronises them; the
  GPU tier runs it). With fixed statistics an image's outputs do not depend on its batch;
* the loader does not shuffle: rank r's shard of global batch b is then images r, r + 2, ... of one
  process's batch b (a distributed sampler of the test's own: the one Lightning inserts for
  training always shuffles);
* plain SGD instead of AdamW: Adam's first step divides each gradient by its own magnitude, so a
  rounding difference in a gradient near zero becomes a whole learning-rate step; SGD's step is
  proportional to the gradient, and the parameters then differ by the gradients' rounding alone.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import lightning as L
import torch
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from mtlpose.paths import CONF
from mtlpose.training.train import build, for_ranks
from tests.helpers.configs import compose_config
from tests.helpers.overrides import TINY_MODEL
from tests.helpers.processes import as_rank
from tests.helpers.trainers import bare_trainer

TASKS = sorted(p.stem for p in (CONF / "tasks").glob("*.yaml"))
WEIGHTINGS = sorted(p.stem for p in (CONF / "weighting").glob("*.yaml"))
# every task configuration with EW, and every strategy on a two-task and the four-task configuration
CASES = [(t, "ew") for t in TASKS] + [(t, w) for t in ("ph", "phbs") for w in WEIGHTINGS if w != "ew"]
STEPS = 3
GLOBAL_BATCH = 4


def overrides(root, tasks: str, weighting: str) -> list[str]:
    return [
        f"data.root={root}",
        "experiment=quick",
        *TINY_MODEL,
        "model.channels_last=true",
        f"tasks={tasks}",
        f"weighting={weighting}",
        f"data.batch_size={GLOBAL_BATCH}",
        "data.num_workers=0",
        "model.optim.optimizer._target_=torch.optim.SGD",
        "~model.optim.optimizer.fused",
        "model.optim.lr=0.01",
    ]


class FixedNorms(L.Callback):
    """Every batch norm in eval mode at every step (the module's ``train()`` at an epoch's start
    would put them back)."""

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        for m in pl_module.modules():
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                m.eval()


def fit(root, tasks: str, weighting: str, devices: int) -> dict[str, torch.Tensor]:
    """The module's state (network and strategy) after :data:`STEPS` steps of one case on
    ``devices`` CPU processes (for more than one, ranks started by the caller with ``LOCAL_RANK``
    etc. set, as SLURM's tasks are); ``initial/<name>``: the parameters before the first step."""
    cfg = compose_config("train", overrides(root, tasks, weighting))
    L.seed_everything(0, verbose=False)
    module, dm = build(cfg)
    initial = {f"initial/{k}": v.detach().clone() for k, v in module.named_parameters()}
    trainer_args = {"accelerator": "cpu", "devices": devices}
    for_ranks(module, dm, trainer_args)

    def unshuffled():
        loader = dm._loader("train", False)
        if devices == 1:
            return loader
        # Lightning always shuffles the sampler it inserts for training: one of the test's own
        return DataLoader(
            loader.dataset,
            batch_size=loader.batch_size,
            sampler=DistributedSampler(loader.dataset, shuffle=False),
            collate_fn=loader.collate_fn,
        )

    dm.train_dataloader = unshuffled
    trainer = bare_trainer(
        **trainer_args,
        strategy="ddp" if devices > 1 else "auto",
        limit_train_batches=STEPS,
        callbacks=[FixedNorms()],
    )
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(does not have many workers|sync_dist=True).*")
        trainer.fit(module, datamodule=dm)
    assert trainer.global_step == STEPS, (tasks, weighting, trainer.global_step)
    state = {k: v.detach().clone() for k, v in module.state_dict().items() if isinstance(v, torch.Tensor)}
    return {**initial, **state}


def worker(rank: int, world: int, port: int, root: str, cases: list[tuple[str, str]], out: str) -> None:
    """One DDP rank (``torch.multiprocessing.spawn``): every case on ``world`` ranks, its states
    saved to ``out/rank<rank>.pt`` keyed ``<tasks>-<weighting>``."""
    as_rank(rank, world, port)
    results = {f"{t}-{w}": fit(root, t, w, world) for t, w in cases}
    torch.save(results, Path(out) / f"rank{rank}.pt")
