"""A toy shared-trunk multi-task model and a driver that calls a strategy the way the module does.

The driver mirrors the training step of the Lightning module: zero the gradients, forward,
``strategy.backward(losses, ctx)``, unscale (as the AMP scaler does), optimiser step, then
``strategy.on_after_optimizer_step``; at each epoch end ``strategy.on_train_epoch_end`` with the
unweighted mean losses. Strategy parameters get their own group without weight decay.
"""

from __future__ import annotations

import io
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import open_dict
from torch import Tensor, nn

from mtlpose.weighting.base import StepContext, Weighting

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


def _compose_strategy(name: str, seed: int = 0) -> Weighting:
    """Instantiate ``conf/weighting/<name>.yaml`` through Hydra's compose API (as a run does)."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose(overrides=[f"+weighting={name}", f"+seed={seed}"])
    return instantiate(cfg.weighting)


class ToyNet(nn.Module):
    """Shared MLP trunk (its last Linear is the last shared layer) + one linear head per task."""

    def __init__(self, num_tasks: int, dim: int = 6, width: int = 12) -> None:
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(dim, width), nn.Tanh(), nn.Linear(width, width), nn.Tanh())
        self.heads = nn.ModuleList(nn.Linear(width, 1) for _ in range(num_tasks))
        # Different target scales per task, so the tasks learn at different rates.
        self.register_buffer("mix", torch.randn(num_tasks, dim) * torch.arange(1, num_tasks + 1)[:, None])

    @property
    def shared(self) -> list[nn.Parameter]:
        return list(self.trunk.parameters())

    @property
    def last_shared(self) -> list[nn.Parameter]:
        return list(self.trunk[2].parameters())

    def losses(self, x: Tensor) -> Tensor:
        """(T,) mean squared errors of the heads on targets ``sin(mix x)``."""
        z = self.trunk(x)
        target = torch.sin(x @ self.mix.T)
        return torch.stack(
            [((h(z).squeeze(-1) - target[:, k]) ** 2).mean() for k, h in enumerate(self.heads)]
        )


class ToyRun:
    """A strategy trained on :class:`ToyNet` by a plain optimiser through the module's calls.

    Args:
        strategy: a freshly instantiated strategy (``setup`` is called here).
        num_tasks: number of tasks T.
        grad_scale: loss scale applied by ``ctx.backward`` and divided out before the step, as AMP.
        seed: seeds the model initialisation.
        rank, world: data-parallel shard: each step's batch is split across ``world`` ranks (an
            initialised process group) and gradients are averaged after the backward, as DDP's
            reducer does; ``world=1`` is one process on the whole batch.
    """

    def __init__(
        self,
        strategy: Weighting,
        num_tasks: int,
        grad_scale: float = 1.0,
        seed: int = 0,
        rank: int = 0,
        world: int = 1,
    ) -> None:
        self.rank, self.world = rank, world
        torch.manual_seed(seed)
        self.model = ToyNet(num_tasks)
        self.strategy = strategy
        strategy.setup("PHBS"[:num_tasks])
        self.grad_scale = grad_scale
        groups = [{"params": list(self.model.parameters())}]
        own = list(strategy.parameters())
        if own:
            groups.append({"params": own, "lr": strategy.param_lr or 1e-2, "weight_decay": 0.0})
        self.opt = torch.optim.AdamW(groups, lr=1e-2, weight_decay=1e-4)
        self.step = 0
        self.epoch = 0
        self.weights: list[Tensor] = []
        self.losses: list[Tensor] = []

    def batch(self) -> Tensor:
        """This rank's share of the step's batch (a function of the step only, so resumed runs see it too)."""
        x = torch.randn(16, self.model.mix.shape[1], generator=torch.Generator().manual_seed(self.step))
        return x[self.rank :: self.world]

    def _backward(self, loss: Tensor, **kwargs) -> None:
        (loss * self.grad_scale).backward(**kwargs)

    def train_step(self) -> Tensor:
        x = self.batch()
        self.opt.zero_grad(set_to_none=True)
        losses = self.model.losses(x)
        ctx = StepContext(
            backward=self._backward,
            shared_params=self.model.shared,
            last_shared_params=self.model.last_shared,
            recompute_losses=lambda: self.model.losses(x),
            step=self.step,
            epoch=self.epoch,
            grad_scale=self.grad_scale,
            params=[p for group in self.opt.param_groups for p in group["params"]],
        )
        weights = self.strategy.backward(losses, ctx)
        for group in self.opt.param_groups:
            for p in group["params"]:
                if p.grad is not None:
                    p.grad /= self.grad_scale
                    if self.world > 1:  # DDP's reducer (a no-op on gradients a strategy synced itself)
                        torch.distributed.all_reduce(p.grad)
                        p.grad /= self.world
        self.opt.step()
        self.strategy.on_after_optimizer_step(losses.detach(), ctx)
        self.step += 1
        self.weights.append(weights)
        self.losses.append(losses.detach())
        return weights

    def train_epoch(self, steps: int) -> None:
        first = len(self.losses)
        for _ in range(steps):
            self.train_step()
        self.strategy.on_train_epoch_end(self.epoch, torch.stack(self.losses[first:]).mean(0))
        self.epoch += 1

    def checkpoint(self) -> bytes:
        """Model, strategy and optimiser state serialised as a checkpoint file would be."""
        buf = io.BytesIO()
        state = {
            "model": self.model.state_dict(),
            "strategy": self.strategy.state_dict(),
            "opt": self.opt.state_dict(),
            "step": self.step,
            "epoch": self.epoch,
        }
        torch.save(state, buf)
        return buf.getvalue()

    def restore(self, blob: bytes) -> None:
        state = torch.load(io.BytesIO(blob), weights_only=True)
        self.model.load_state_dict(state["model"])
        self.strategy.load_state_dict(state["strategy"])
        self.opt.load_state_dict(state["opt"])
        self.step, self.epoch = state["step"], state["epoch"]


@pytest.fixture
def compose_strategy():
    """Factory: ``compose_strategy(name, seed=0)`` -> the strategy of ``conf/weighting/<name>.yaml``."""
    return _compose_strategy


@pytest.fixture
def toy_run():
    """Factory: ``toy_run(strategy, num_tasks, grad_scale=1.0)`` -> :class:`ToyRun`."""
    return ToyRun


@pytest.fixture(scope="session")
def toy_data(tmp_path_factory):
    """A small generated dataset (16 / 8 / 8 images, 128 px) for short end-to-end runs."""
    from mtlpose.data.toy import write_toy_dataset

    return write_toy_dataset(tmp_path_factory.mktemp("toy") / "ds")


@pytest.fixture
def train_config(toy_data, tmp_path):
    """Factory: ``train_config(*overrides, out=dir)`` -> the composed ``train`` config of a short run.

    The quick profile on the toy dataset, one-step logging, a sqlite MLflow store in ``tmp_path``.
    """

    def make(*overrides: str, out: Path | None = None):
        out = out or tmp_path / "run"
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
            cfg = compose(
                "train",
                return_hydra_config=True,
                overrides=[
                    "experiment=quick",
                    "tasks=ph",
                    # a tiny backbone and the former quick schedule: these tests are about the strategies
                    "model.backbone.name=test_efficientnet",
                    "model.backbone.pretrained=false",
                    "model.backbone.freeze=0",
                    "trainer.max_epochs=2",
                    "data.batch_size=16",
                    "model.optim.lr=1e-3",
                    f"data.root={toy_data}",
                    "data.cache_images=false",
                    "trainer.log_every_n_steps=1",
                    f"paths.output_dir={out}",
                    f"tracking.uri=sqlite:///{tmp_path}/mlflow.db",
                    "tracking.log_checkpoint=false",
                    *overrides,
                ],
            )
        # As a real run: ``${hydra:...}`` interpolations (run-dir and choice names) resolve.
        HydraConfig.instance().set_config(cfg)
        with open_dict(cfg):
            del cfg["hydra"]
        return cfg

    return make
