"""DWA: dynamic weight average (Liu, Johns and Davison, "End-to-end multi-task learning with attention",
CVPR 2019).

Follows the original code (lorenmt/mtan, ``im2im_pred``) and LibMTL's ``DWA``, which agree: weights 1
in epochs 0 and 1; from epoch 2 on ``w = K * softmax(r / temperature)`` over the K tasks, with
``r_k = Lbar_k(e-1) / Lbar_k(e-2)``, the ratio of the two previous epochs' mean *unweighted* training
losses, fixed for the whole epoch. Not the iteration-window variant of nash-mtl/FAMO.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import torch
from torch import Tensor

from mtlpose.parallel import all_mean
from mtlpose.weighting.base import StepContext, Weighting, check_range

log = logging.getLogger(__name__)


class DWA(Weighting):
    """Dynamic weight average from the previous two epochs' loss ratios.

    Scale: the weights sum to K, the number of tasks (EW's sum convention; equal ratios give weights 1).
    State (checkpointed buffers): the last two epoch means and the current weights, so a run
    resumed at an epoch boundary uses the same weights. With one task the weight is always 1.

    Args:
        temperature: the softmax temperature (the paper's T, 2.0); larger is closer to equal weights.
    """

    def __init__(self, *, temperature: float) -> None:
        super().__init__()
        check_range("temperature", temperature, low=0, open_low=True)
        self.temperature = temperature

    def setup(self, task_codes: Sequence[str]) -> None:
        super().setup(task_codes)
        # history[0] = epoch e-2, history[1] = epoch e-1 (mean unweighted training losses).
        self.register_buffer("history", torch.zeros(2, self.num_tasks))
        self.register_buffer("epochs_seen", torch.zeros((), dtype=torch.long))
        self.register_buffer("weights", torch.ones(self.num_tasks))

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        weights = self.weights.to(losses)
        ctx.backward((weights * losses).sum())
        return weights.detach().clone()

    @torch.no_grad()
    def on_train_epoch_end(self, epoch: int, mean_losses: Tensor) -> None:
        self.history[0] = self.history[1]
        self.history[1] = all_mean(mean_losses).to(self.history)  # every DDP rank: the global means
        self.epochs_seen += 1
        if self.epochs_seen < 2:
            return
        if not (self.history[0] > 0).all():
            # Ratios of non-positive losses are meaningless: fall back to equal weights.
            log.warning("DWA: non-positive epoch mean loss %s, using weights 1", self.history[0].tolist())
            self.weights.fill_(1.0)
            return
        ratio = self.history[1] / self.history[0]
        self.weights.copy_(self.num_tasks * torch.softmax(ratio / self.temperature, dim=0))
