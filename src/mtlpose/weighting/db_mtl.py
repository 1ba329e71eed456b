"""DB-MTL: dual-balancing multi-task learning (Lin et al., "Dual-Balancing for Multi-Task Learning", 2023).

Two balancings, as in LibMTL's ``DB_MTL``: loss scales, by back-propagating ``log L_k`` instead of
``L_k``; gradient magnitudes, by an exponential moving average ``m_k`` of each task's shared
gradient ``g_k = grad log L_k``, ``m_k <- g_k + (beta / t^beta_sigma) (m_k - g_k)`` at step ``t``,
then the update ``d = sum_k (max_j ||m_j|| / ||m_k||) m_k``: every task contributes the magnitude of
the largest. The heads receive their own task's ``grad log L_k``.

Deviation: none in the update. As in LibMTL the average starts at zero without bias correction, so
the first step's update is ``1 - beta`` times the gradient (the notes flag this; kept for parity).
"""

from __future__ import annotations

import torch
from torch import Tensor

from mtlpose.parallel import all_mean
from mtlpose.weighting.base import StepContext, Weighting, check_range


class DBMTL(Weighting):
    """DB-MTL on the shared parameters.

    Scale: the returned weights ``max_j ||m_j|| / ||m_k||`` apply to the averaged log-loss gradients
    (>= 1, the largest task 1). State: the (T, P) moving average and the step count (checkpointed).
    Cost: T backward passes per step and T x P floats of memory.

    Args:
        beta: moving-average coefficient at step 1 (0.9 ... 0.99 in the paper's experiments).
        beta_sigma: decay exponent of the coefficient, ``beta / t^beta_sigma``.
        eps: added to the losses before the log and to the norms.
    """

    def __init__(self, *, beta: float, beta_sigma: float, eps: float = 1e-8) -> None:
        super().__init__()
        check_range("beta", beta, low=0, high=1, open_high=True)
        check_range("beta_sigma", beta_sigma, low=0, high=1)
        check_range("eps", eps, low=0)
        self.beta, self.beta_sigma, self.eps = beta, beta_sigma, eps
        self.average: Tensor | None = None
        self.steps = 0

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        if losses.shape[0] == 1:
            return self.sum_backward(losses, ctx)
        # grad log L = grad L / L. Dividing by the rank-averaged loss (a constant) instead of taking
        # the log keeps DDP exact: the mean over ranks of grad L_r / mean(L) is grad log of the
        # global batch's loss, where a mean of per-rank log gradients would not be.
        scale = all_mean(losses) + self.eps
        grads = self.per_task_backward(ctx.transformed(losses, lambda loss, k: loss / scale[k]), ctx)
        self.steps += 1
        if self.average is None or self.average.shape != grads.shape:
            self.average = torch.zeros_like(grads)
        coef = self.beta / self.steps**self.beta_sigma
        self.average = grads + coef * (self.average.to(grads) - grads)
        norms = self.average.norm(dim=1)
        weights = norms.max() / (norms + self.eps)
        self.write_gradient(weights @ self.average, ctx.shared_params, ctx.grad_scale)
        return weights.to(losses.dtype)

    def get_extra_state(self) -> dict:
        return {"average": None if self.average is None else self.average.cpu(), "steps": self.steps}

    def set_extra_state(self, state: dict) -> None:
        self.average, self.steps = state["average"], int(state["steps"])
