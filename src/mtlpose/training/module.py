"""MTLModule: the LightningModule that trains the active tasks through a weighting strategy.

Manual optimisation for every strategy, so loss-level and gradient-level strategies share one step:
forward -> (T,) losses in task order -> ``strategy.backward`` -> gradient clipping (after AMP unscaling) ->
``optimizer.step`` -> ``strategy.on_after_optimizer_step`` -> logging. The module never asks which
tasks or which strategy it holds.
"""

from __future__ import annotations

import contextlib
import logging
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence

import lightning as L
import numpy as np
import torch
from omegaconf import OmegaConf
from torch import Tensor

from mtlpose import runs
from mtlpose.model.network import MultiTaskNet
from mtlpose.parallel import global_batch, world_size
from mtlpose.paths import task_config
from mtlpose.tasks.base import Task, build_tasks
from mtlpose.weighting.base import StepContext, Weighting

# relative deviation from uniform weights above which a strategy counts as acting at a step
ACTING_TOL = 0.01

__all__ = ["MTLModule", "build_tasks"]

log = logging.getLogger(__name__)


def load_tasks(names: Sequence[str], overrides: Mapping[str, Mapping] | None = None) -> list[Task]:
    """Build tasks from ``conf/task/<name>.yaml``, where their defaults live. Public API, for scripts
    and notebooks: the benchmarks (``bench/``) and the tests build their tasks with it.

    Args:
        names: task names in order, e.g. ``["pose", "heatmap"]``.
        overrides: per task name, keyword values that replace the yaml's.
    """
    overrides = overrides or {}
    return build_tasks({n: OmegaConf.merge(task_config(n), overrides.get(n, {})) for n in names})


class MTLModule(L.LightningModule):
    """Multi-task training, validation and test.

    Args:
        net: the network (heads keyed by task name).
        tasks: the active tasks, in loss order.
        weighting: the strategy (an ``nn.Module``, so its state is checkpointed); ``setup`` is
            called here with the task codes, before the optimiser is built.
        lr: AdamW learning rate (the paper: 5e-4).
        weight_decay: AdamW weight decay of the network parameters.
        milestones: fractions of ``max_epochs`` at which the LR is multiplied by ``gamma``.
        gamma: LR decay factor (0.1).
        max_epochs: training epochs (for the milestones).
        grad_clip: gradient-norm clip (1.0, as SPNv2); 0 or None disables it.
        optimizer: ``optimizer(param_groups, lr=...)`` (a ``_partial_`` config); None: AdamW,
            the paper's.
    """

    def __init__(
        self,
        *,
        net: MultiTaskNet,
        tasks: Sequence[Task],
        weighting: Weighting,
        lr: float,
        weight_decay: float,
        milestones: Sequence[float],
        gamma: float,
        max_epochs: int,
        grad_clip: float | None,
        optimizer: Callable[..., torch.optim.Optimizer] | None = None,
    ) -> None:
        super().__init__()
        self.automatic_optimization = False
        self.net = net
        self.tasks = list(tasks)
        self.codes = [t.code for t in self.tasks]
        self.weighting = weighting
        self.weighting.setup(self.codes)
        self.lr, self.weight_decay = lr, weight_decay
        self.milestones = sorted({max(1, round(f * max_epochs)) for f in milestones})
        self.gamma, self.max_epochs, self.grad_clip = gamma, max_epochs, grad_clip
        self.make_optimizer = optimizer or torch.optim.AdamW
        self._epoch_losses: list[Tensor] = []
        self._epoch_weights: list[Tensor] = []
        self._acting = [0, 0]  # steps whose weights are not uniform, steps (this process's fit)
        self._per_image: dict[str, dict[str, list]] = {}
        # the test sets as their metrics are prefixed (the data module's test_splits): "test", or
        # "test/<domain>" for each domain; the Lightning test loader i is test set i
        self.test_splits: list[str] = ["test"]
        self.test_rows: dict[str, list[dict]] = {}  # test set -> per-image rows, after the test epoch

    # -- optimisation ------------------------------------------------------------------------------

    def configure_optimizers(self):
        groups = [
            {
                "params": [p for p in self.net.parameters() if p.requires_grad],
                "weight_decay": self.weight_decay,
            }
        ]
        own = [p for p in self.weighting.parameters() if p.requires_grad]
        if own:
            groups.append({"params": own, "lr": self.weighting.param_lr or self.lr, "weight_decay": 0.0})
        opt = self.make_optimizer(groups, lr=self.lr)
        sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=self.milestones, gamma=self.gamma)
        return [opt], [{"scheduler": sched, "interval": "epoch"}]

    def loss_terms(self, outputs: Mapping, batch: Mapping[str, Tensor]) -> list[Tensor]:
        """The T unweighted task losses, in task order."""
        return [t.loss(outputs[t.name], batch) for t in self.tasks]

    def losses(self, outputs: Mapping, batch: Mapping[str, Tensor]) -> Tensor:
        """(T,) unweighted task losses, in task order."""
        return torch.stack(self.loss_terms(outputs, batch))

    def _grad_scale(self) -> float:
        scaler = getattr(getattr(self.trainer, "precision_plugin", None), "scaler", None)
        return float(scaler.get_scale()) if scaler is not None else 1.0

    def training_step(self, batch, batch_idx):
        # every rank's losses (and FAMO's recomputed ones) normalised over the global batch
        with global_batch():
            self._step(batch)

    def _step(self, batch) -> None:
        opt, tasks = self.optimizers(), self.tasks
        feats = self.net.features(batch["image"])
        terms = self.loss_terms(self.net.run_heads(feats), batch)
        losses = torch.stack(terms)

        def recompute() -> Tensor:
            # Same batch, after the step, train mode (what FAMO compares); BN running stats see it twice.
            with torch.no_grad():
                return self.losses(self.net(batch["image"]), batch)

        ctx = StepContext(
            backward=self.manual_backward,
            shared_params=self.net.shared_params(),
            last_shared_params=self.net.last_shared_params(),
            recompute_losses=recompute,
            step=self.global_step,
            epoch=self.current_epoch,
            grad_scale=self._grad_scale(),
            no_sync=self._no_sync,
            params=[p for p in self.parameters() if p.requires_grad],
            features=feats,
            loss_terms=terms,
            losses=losses,
            task_params=[[p for p in self.net.heads[t.name].parameters() if p.requires_grad] for t in tasks],
        )
        opt.zero_grad(set_to_none=True)
        weights = self.weighting.backward(losses, ctx).detach()
        opt.step()  # clips in on_before_optimizer_step
        self.weighting.on_after_optimizer_step(losses.detach(), ctx)
        self._epoch_losses.append(losses.detach())
        self._epoch_weights.append(weights)
        # the strategy acts at a step when its weights are not uniform (EW's direction) within 1 %
        self._acting[0] += int(bool(((weights / weights.mean()) - 1).abs().max() > ACTING_TOL))
        self._acting[1] += 1
        B = batch["image"].shape[0]
        logs = {"train/loss": (weights * losses.detach()).sum()}
        for k, c in enumerate(self.codes):
            logs[f"train/loss_{c}"] = losses[k].detach()
            logs[runs.weight_key(c, epoch=False)] = weights[k]
        self.log_dict(logs, on_step=True, on_epoch=False, batch_size=B)

    def on_before_optimizer_step(self, optimizer) -> None:
        # Lightning calls this inside opt.step(), after an AMP scaler has unscaled the gradients of an
        # optimizer that does not unscale them itself. Lightning's own clipping refuses a fused
        # optimizer under mixed precision (it would clip scaled gradients); here a fused one is
        # unscaled first (GradScaler then skips its own unscale), and bf16 has no scaler at all, so
        # the clip acts on true gradient norms with every optimizer and precision.
        if not self.grad_clip:
            return
        scaler = getattr(getattr(self.trainer, "precision_plugin", None), "scaler", None)
        if scaler is not None and getattr(optimizer, "_step_supports_amp_scaling", False):
            scaler.unscale_(optimizer)
        params = [p for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
        torch.nn.utils.clip_grad_norm_(params, self.grad_clip)

    def _no_sync(self):
        """DDP's reducer off for the backward passes inside (per-task passes average themselves)."""
        strategy = self._trainer.strategy if self._trainer is not None else None
        block = getattr(strategy, "block_backward_sync", None)
        return block() if block is not None else contextlib.nullcontext()

    def _epoch_means(self) -> tuple[Tensor, Tensor]:
        return torch.stack(self._epoch_losses).mean(0), torch.stack(self._epoch_weights).mean(0)

    def on_train_batch_end(self, outputs, batch, batch_idx) -> None:
        # Epoch means are logged with the epoch's last batch, so callbacks see them at epoch end
        # (Lightning calls the callbacks' on_train_epoch_end before the module's).
        if batch_idx + 1 == self.trainer.num_training_batches:
            mean_losses, mean_weights = self._epoch_means()
            logs = {}
            for k, c in enumerate(self.codes):
                logs[f"train/loss_{c}_epoch"] = mean_losses[k]
                logs[runs.weight_key(c)] = mean_weights[k]
            if len(self.codes) > 1:  # the share of the steps so far at which the strategy acted
                logs[runs.ACTING_SHARE] = self._acting[0] / max(self._acting[1], 1)
            self.log_dict(logs, on_step=False, on_epoch=True)

    def on_train_epoch_end(self) -> None:
        if self._epoch_losses:
            self.weighting.on_train_epoch_end(self.current_epoch, self._epoch_means()[0])
        self._epoch_losses.clear()
        self._epoch_weights.clear()
        self.lr_schedulers().step()

    # -- evaluation --------------------------------------------------------------------------------

    @torch.no_grad()
    def evaluate_batch(self, batch) -> tuple[Tensor, dict[str, dict[str, np.ndarray]], dict]:
        """Losses (T,), per-image metrics {code: {metric: (B,)}} and decoded outputs {code: dict}."""
        outputs = self.net(batch["image"])
        losses = self.losses(outputs, batch)
        metrics, decoded = {}, {}
        for t in self.tasks:
            decoded[t.code] = t.decode(outputs[t.name], batch)
            metrics[t.code] = t.metrics(decoded[t.code], batch)
        return losses, metrics, decoded

    def summarize(self, per_image: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, float]:
        """{``<code>/<metric>``: value} over a split, from per-image metrics {code: {metric: (N,)}}."""
        out = {}
        for t in self.tasks:
            if t.code in per_image:
                out.update({f"{t.code}/{k}": v for k, v in t.summarize(per_image[t.code]).items()})
        return out

    def _eval_step(self, split: str, batch) -> dict:
        losses, metrics, _ = self.evaluate_batch(batch)
        acc = self._per_image.setdefault(split, {})
        acc.setdefault("index", []).append(batch["index"].cpu().numpy())
        for code, m in metrics.items():
            for k, v in m.items():
                acc.setdefault(code, defaultdict(list))[k].append(np.asarray(v))
        B = batch["image"].shape[0]
        self.log_dict(
            {f"{split}/loss_{c}": losses[k] for k, c in enumerate(self.codes)},
            on_step=False,
            on_epoch=True,
            batch_size=B,
            sync_dist=world_size() > 1,
            add_dataloader_idx=False,  # the split name says which test set
        )
        return metrics

    def _gather(self, split: str) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
        """This split's per-image metrics over every rank, each image once, in dataset order.

        Under DDP each rank evaluates a shard (the sampler pads the shards with repeated images),
        and a median over one shard is not the split's median: gather, then drop the repeats.
        """
        acc = self._per_image.pop(split, {})
        index = np.concatenate(acc.pop("index", [np.zeros(0, dtype=np.int64)]))
        local = {code: {k: np.concatenate(v) for k, v in m.items()} for code, m in acc.items()}
        if world_size() > 1:
            parts: list = [None] * world_size()
            torch.distributed.all_gather_object(parts, (index, local))
            index = np.concatenate([p[0] for p in parts])
            local = {
                code: {k: np.concatenate([p[1][code][k] for p in parts]) for k in m}
                for code, m in parts[0][1].items()
            }
        index, first = np.unique(index, return_index=True)
        return index, {code: {k: v[first] for k, v in m.items()} for code, m in local.items()}

    def _eval_epoch_end(self, split: str) -> None:
        index, per_image = self._gather(split)
        if per_image:
            out = self.summarize(per_image)
            self.log_dict(
                {f"{split}/{k}": v for k, v in out.items()},
                sync_dist=world_size() > 1,
                add_dataloader_idx=False,
            )
        if split in self.test_splits:
            cols = {f"{c}/{k}": v for c, m in per_image.items() for k, v in m.items()}
            self.test_rows[split] = [
                {"index": int(i), **{name: float(v[j]) for name, v in cols.items()}}
                for j, i in enumerate(index)
            ]

    def validation_step(self, batch, batch_idx):
        self._eval_step("val", batch)

    def on_validation_epoch_end(self) -> None:
        self._eval_epoch_end("val")

    def test_step(self, batch, batch_idx, dataloader_idx: int = 0):
        self._eval_step(self.test_splits[dataloader_idx], batch)

    def on_test_epoch_end(self) -> None:
        for split in self.test_splits:
            self._eval_epoch_end(split)

    def evaluate(self, loader) -> dict[str, float]:
        """Summary metrics over a loader without logging (e.g. the untrained network's baseline)."""
        was_training = self.training
        self.eval()
        per_image: dict[str, dict[str, list]] = {}
        for batch in loader:
            batch = {k: v.to(self.device) for k, v in batch.items()}
            _, metrics, _ = self.evaluate_batch(batch)
            for code, m in metrics.items():
                for k, v in m.items():
                    per_image.setdefault(code, defaultdict(list))[k].append(np.asarray(v))
        self.train(was_training)
        return self.summarize({c: {k: np.concatenate(v) for k, v in m.items()} for c, m in per_image.items()})
