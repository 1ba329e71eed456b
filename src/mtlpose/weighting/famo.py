"""FAMO: fast adaptive multitask optimization (Liu et al., NeurIPS 2023).

Follows the official code (Cranial-XIX/FAMO, ``methods/weight_methods.py``) and LibMTL's ``FAMO``:
logits ``xi`` (init 0), ``z = softmax(xi)``, ``D_k = L_k - min_loss + 1e-8`` and
``c = sum_k z_k / D_k``; the loss ``sum_k z_k log D_k / c`` puts weight ``z_k / (c D_k)`` on
``grad L_k``. After the optimiser step a no-grad forward on the same batch gives ``D'``, and the
logits take an Adam step along ``(dz/dxi)^T (log D - log D')``.
Deviations: ``D`` is clamped at 1e-8 (a loss at or below ``min_loss`` would give log 0 or NaN),
and the official ``max_norm`` clip is left to the module's gradient clipping.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from mtlpose.parallel import all_mean
from mtlpose.weighting.base import AdamLogits, StepContext, Weighting, check_range

_EPS = 1e-8


class FAMO(Weighting):
    """FAMO: balances the tasks' log-loss decrease rates with O(1) cost in T.

    Scale: the effective weights ``z_k / (c D_k)`` sum to 1 (as in the paper); at the start they
    are proportional to ``1 / L_k``. Cost: one backward plus one extra no-grad forward per step
    (``ctx.recompute_losses``; in train mode it also updates BatchNorm running statistics).
    The logits and their Adam moments are buffers of this module (checkpointed); they are stepped
    here, not by the model's optimiser. With one task the loss is ``L`` (weight 1) and no extra
    forward runs.

    Args:
        lr: Adam learning rate of the logits (0.025 in the paper's experiments).
        weight_decay: Adam L2 coefficient gamma on the logits (1e-3 in the NYUv2/QM9/CelebA runs).
        min_loss: lower bound ``m`` of every loss (0 for non-negative losses).
    """

    def __init__(self, *, lr: float, weight_decay: float, min_loss: float) -> None:
        super().__init__()
        check_range("lr", lr, low=0, open_low=True)
        check_range("weight_decay", weight_decay, low=0)
        self.lr, self.weight_decay, self.min_loss = lr, weight_decay, min_loss

    def setup(self, task_codes: Sequence[str]) -> None:
        super().setup(task_codes)
        self.logits = AdamLogits(self.num_tasks, lr=self.lr, weight_decay=self.weight_decay)

    def _log_gap(self, losses: Tensor) -> Tensor:
        return torch.log((losses.detach().float() - self.min_loss + _EPS).clamp_min(_EPS))

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        if losses.shape[0] == 1:
            return self.sum_backward(losses, ctx)
        z = torch.softmax(self.logits.value, dim=0)
        gap = torch.exp(self._log_gap(all_mean(losses)))  # the global batch's loss under DDP
        weights = z / (gap * (z / gap).sum())
        weights = weights.to(losses)
        ctx.backward((weights * losses).sum())
        return weights

    def on_after_optimizer_step(self, losses: Tensor, ctx: StepContext) -> None:
        if losses.shape[0] == 1:
            return
        if ctx.recompute_losses is None:
            raise RuntimeError("FAMO needs ctx.recompute_losses (a no-grad forward after the step)")
        with torch.no_grad():
            new_losses = ctx.recompute_losses()
        delta = (self._log_gap(all_mean(losses)) - self._log_gap(all_mean(new_losses))).to(self.logits.value)
        if not torch.isfinite(delta).all():
            return
        z = torch.softmax(self.logits.value, dim=0)
        # Softmax Jacobian transpose times delta: dz_i/dxi_j = z_i (1[i=j] - z_j).
        self.logits.step(z * (delta - (z * delta).sum()))
