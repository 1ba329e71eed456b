"""A toy network and toy tasks that fit :class:`~mtlpose.training.module.MTLModule`, trained by a
real ``lightning.Trainer`` on the CPU.

The strategy tests drive the module users run: its manual-optimisation step (forward, the
strategy's backward, gradient clipping, the optimiser and the LR schedule, the strategy hooks) is
Lightning's and the module's own. Only the network and the tasks are small: a shared MLP trunk
(its last Linear is the last shared layer) and one linear regression head per task, on a fixed
dataset of ``sin`` targets whose scales differ per task, so the tasks learn at different rates.
The samples are reshuffled every epoch by a ``DistributedSampler`` with a fixed seed, in one process
as under DDP, so a one-process batch is exactly the union of the ranks' batches. Weights are read
each step from what the module logs (``weight/<code>``).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import lightning as L
import numpy as np
import torch
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.plugins.precision import MixedPrecision
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from mtlpose.paths import CONF
from mtlpose.tasks.base import Task
from mtlpose.training.module import MTLModule
from mtlpose.weighting.base import Weighting
from tests.helpers.configs import compose_config
from tests.helpers.processes import as_rank

STRATEGIES = sorted(p.stem for p in (CONF / "weighting").glob("*.yaml"))
CODES = "PHBS"

DIM, WIDTH = 6, 12  # input and trunk width
SIZE, BATCH = 64, 16  # dataset size and (global) batch: 4 steps an epoch
EPOCHS = 4
LR, WEIGHT_DECAY, GRAD_CLIP = 1e-2, 1e-4, 1.0  # the clip of a run; the toy's gradients reach it
MILESTONES, GAMMA = (0.5,), 0.1  # the LR drops tenfold after half the epochs
DATA_SEED = 0  # the order of the samples (shuffled every epoch), whatever the initialisation seed


def compose_strategy(name: str, seed: int = 0) -> Weighting:
    """Instantiate ``conf/weighting/<name>.yaml`` through Hydra's compose API (as a run does)."""
    return instantiate(compose_config(None, [f"+weighting={name}", f"+seed={seed}"]).weighting)


class ToyTask(Task):
    """Regression of column ``index`` of ``batch["target"]`` (mean squared error)."""

    def __init__(self, code: str, index: int) -> None:
        super().__init__()
        self.code = code
        self.index = index
        self.name = f"toy_{code.lower()}"

    @property
    def targets(self) -> Mapping[str, Mapping]:
        return {}

    def build_head(self, channels: int, strides: Sequence[int]) -> nn.Module:
        return nn.Linear(channels, 1)

    def loss(self, pred: Tensor, batch: Mapping[str, Tensor]) -> Tensor:
        return ((pred - batch["target"][:, self.index]) ** 2).mean()

    def decode(self, pred, batch, outputs=None) -> dict[str, Tensor]:
        return {"value": pred.detach()}

    def metrics(self, decoded, batch) -> dict[str, np.ndarray]:
        err = (decoded["value"] - batch["target"][:, self.index]).abs()
        return {"abs_err": err.cpu().numpy()}


def toy_tasks(num_tasks: int) -> list[ToyTask]:
    return [ToyTask(CODES[k], k) for k in range(num_tasks)]


class ToyNet(nn.Module):
    """What the module needs of a network: the shared features, outputs keyed by task name, the
    shared parameters."""

    def __init__(self, tasks: Sequence[Task]) -> None:
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(DIM, WIDTH), nn.Tanh(), nn.Linear(WIDTH, WIDTH), nn.Tanh())
        self.heads = nn.ModuleDict({t.name: t.build_head(WIDTH, [1]) for t in tasks})

    def features(self, image: Tensor) -> list[Tensor]:
        return [self.trunk(image)]

    def run_heads(self, feats: list[Tensor]) -> dict[str, Tensor]:
        return {name: head(feats[0]).squeeze(-1) for name, head in self.heads.items()}

    def forward(self, image: Tensor) -> dict[str, Tensor]:
        return self.run_heads(self.features(image))

    def shared_params(self) -> list[nn.Parameter]:
        return [p for p in self.trunk.parameters() if p.requires_grad]

    def last_shared_params(self) -> list[nn.Parameter]:
        return [p for p in self.trunk[2].parameters() if p.requires_grad]


class ToyData(Dataset):
    """``SIZE`` fixed samples ``{"image": x, "target": sin(mix x)}``; task k's targets scaled by k+1."""

    def __init__(self, num_tasks: int) -> None:
        gen = torch.Generator().manual_seed(1234)
        self.x = torch.randn(SIZE, DIM, generator=gen)
        mix = torch.randn(num_tasks, DIM, generator=gen) * torch.arange(1, num_tasks + 1)[:, None]
        self.y = torch.sin(self.x @ mix.T)

    def __len__(self) -> int:
        return SIZE

    def __getitem__(self, i: int) -> dict[str, Tensor]:
        return {"image": self.x[i], "target": self.y[i], "index": torch.tensor(i)}

    def full_batch(self) -> dict[str, Tensor]:
        return {"image": self.x, "target": self.y, "index": torch.arange(SIZE)}


class LossScale(MixedPrecision):
    """The AMP plugin with a CPU ``GradScaler`` at a fixed scale, the forward left in float32.

    Lightning scales every ``manual_backward`` and unscales before the optimiser step as it does on
    a GPU with ``16-mixed``; without autocast the only difference from a float32 run is the scale.
    """

    def __init__(self, scale: float) -> None:
        scaler = torch.amp.GradScaler("cpu", init_scale=scale, growth_interval=10**9)
        super().__init__("16-mixed", "cpu", scaler=scaler)

    def autocast_context_manager(self):
        return contextlib.nullcontext()


class WeightLog(L.Callback):
    """Each step's logged ``weight/<code>`` and ``train/loss_<code>`` (what the module reports) and
    the indices of the samples the step's batch held on this rank."""

    def __init__(self) -> None:
        self.weights: list[Tensor] = []
        self.losses: list[Tensor] = []
        self.indices: list[Tensor] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        m = trainer.callback_metrics
        self.indices.append(batch["index"].clone())
        self.weights.append(torch.stack([m[f"weight/{c}"].clone() for c in pl_module.codes]))
        self.losses.append(torch.stack([m[f"train/loss_{c}"].clone() for c in pl_module.codes]))


def dataset_losses(module: MTLModule, data: ToyData) -> Tensor:
    """(T,) the module's unweighted task losses on the whole dataset (no gradient)."""
    with torch.no_grad():
        batch = data.full_batch()
        return module.losses(module.net(batch["image"]), batch)


@dataclass
class Fit:
    """A finished toy fit: the module, its trainer and what each step logged.

    Attributes:
        weights, losses: (steps, T) the logged ``weight/<code>`` and ``train/loss_<code>``.
        indices: per step, the dataset indices of this rank's batch.
        initial_losses: (T,) the losses of the untrained network on the whole dataset.
        checkpoints: epoch -> checkpoint file, when the fit saved them.
    """

    module: MTLModule
    trainer: L.Trainer
    weights: Tensor
    losses: Tensor
    indices: list[Tensor]
    initial_losses: Tensor
    data: ToyData
    checkpoints: dict[int, Path] = field(default_factory=dict)

    def full_losses(self) -> Tensor:
        """(T,) the network's losses on the whole dataset, now."""
        return dataset_losses(self.module, self.data)

    def state(self) -> dict[str, Tensor]:
        """The module's state dict (network and strategy, generator states included), cloned."""
        out = {}
        for k, v in self.module.state_dict().items():
            if isinstance(v, Mapping):  # a strategy's extra state (e.g. its generator's state)
                out.update({f"{k}.{kk}": vv.clone() for kk, vv in v.items() if torch.is_tensor(vv)})
            elif torch.is_tensor(v):
                out[k] = v.detach().clone()
        return out


def fit(
    strategy: Weighting,
    num_tasks: int = 3,
    *,
    epochs: int = EPOCHS,
    seed: int = 0,
    grad_clip: float | None = GRAD_CLIP,
    ckpt_path: str | Path | None = None,
    checkpoint_dir: str | Path | None = None,
    plugins: Sequence = (),
    callbacks: Sequence[L.Callback] = (),
    devices: int = 1,
    ddp: bool = False,
) -> Fit:
    """Train ``strategy`` on the toy for ``epochs`` epochs through ``MTLModule`` and ``lightning.Trainer``.

    Args:
        strategy: a freshly instantiated strategy (the module calls ``setup``).
        num_tasks: T.
        epochs: the trainer's ``max_epochs``; the module's schedule is always for ``EPOCHS``, so a
            run stopped early and resumed has the schedule of the uninterrupted one.
        seed: seeds the network initialisation (``seed_everything``).
        grad_clip: the module's gradient-norm clip.
        ckpt_path: resume from this Lightning checkpoint.
        checkpoint_dir: save a checkpoint at every epoch end there (``epoch=<e>.ckpt``, as a run's
            ``ModelCheckpoint`` does), listed in :attr:`Fit.checkpoints`.
        plugins: trainer plugins (e.g. :class:`LossScale`).
        callbacks: extra callbacks.
        devices, ddp: ``devices`` CPU processes under Lightning's DDP strategy (processes started by
            the caller with ``LOCAL_RANK`` etc. set); each rank loads ``BATCH / devices`` samples a
            step through the distributed sampler.
    """
    if ddp and seed != DATA_SEED:
        raise ValueError("under DDP the seed also seeds the sampler Lightning inserts: use DATA_SEED")
    L.seed_everything(seed, verbose=False)
    tasks = toy_tasks(num_tasks)
    module = MTLModule(
        net=ToyNet(tasks),
        tasks=tasks,
        weighting=strategy,
        lr=LR,
        weight_decay=WEIGHT_DECAY,
        milestones=MILESTONES,
        gamma=GAMMA,
        max_epochs=EPOCHS,
        grad_clip=grad_clip,
    )
    log = WeightLog()
    cbs: list[L.Callback] = [log, *callbacks]
    if checkpoint_dir is not None:
        cbs.append(
            ModelCheckpoint(dirpath=str(checkpoint_dir), filename="{epoch}", save_top_k=-1, every_n_epochs=1)
        )
    trainer = L.Trainer(
        accelerator="cpu",
        devices=devices,
        strategy="ddp" if ddp else "auto",
        max_epochs=epochs,
        logger=False,
        enable_checkpointing=checkpoint_dir is not None,
        enable_progress_bar=False,
        enable_model_summary=False,
        limit_val_batches=0,
        num_sanity_val_steps=0,
        plugins=list(plugins) or None,
        callbacks=cbs,
        default_root_dir=str(checkpoint_dir) if checkpoint_dir is not None else None,
    )
    data = ToyData(num_tasks)
    initial = dataset_losses(module, data)
    if ddp:  # Lightning inserts a shuffling DistributedSampler, seeded by ``seed_everything``
        loader = DataLoader(data, batch_size=BATCH // devices)
    else:  # the same order in one process: global batch b of epoch e is the ranks' batches b together
        sampler = DistributedSampler(data, num_replicas=1, rank=0, shuffle=True, seed=DATA_SEED)
        loader = DataLoader(data, batch_size=BATCH, sampler=sampler)
    with warnings.catch_warnings():
        # The toy has no validation data and its loader no workers; the epoch-level logs are not
        # synced across ranks (as in a run); a resumed fit needs no ModelCheckpoint state.
        for message in ("does not have many workers", "no `val_dataloader`", "sync_dist=True", "ckpt_path"):
            warnings.filterwarnings("ignore", message=f".*{message}.*")
        trainer.fit(module, train_dataloaders=loader, ckpt_path=str(ckpt_path) if ckpt_path else None)
    checkpoints = {}
    if checkpoint_dir is not None:
        checkpoints = {int(p.stem.split("=")[1]): p for p in Path(checkpoint_dir).glob("epoch=*.ckpt")}
    return Fit(
        module=module,
        trainer=trainer,
        weights=torch.stack(log.weights) if log.weights else torch.zeros(0, num_tasks),
        losses=torch.stack(log.losses) if log.losses else torch.zeros(0, num_tasks),
        indices=log.indices,
        initial_losses=initial,
        data=data,
        checkpoints=checkpoints,
    )


def ddp_worker(rank: int, world: int, port: int, names: Sequence[str], out: str) -> None:
    """One DDP rank (started by ``torch.multiprocessing.spawn``): every strategy in ``names`` fitted
    with Lightning's ``ddp`` strategy on gloo (the environment of an externally launched rank, so
    Lightning starts no processes itself); saves ``{name: {"weights", "state", "indices"}}`` to
    ``out/rank<rank>.pt``."""
    as_rank(rank, world, port)
    results = {}
    for name in names:
        run = fit(compose_strategy(name), devices=world, ddp=True)
        results[name] = {"weights": run.weights, "state": run.state(), "indices": run.indices}
    torch.save(results, Path(out) / f"rank{rank}.pt")
