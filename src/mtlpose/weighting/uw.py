"""UW: uncertainty weighting (Kendall, Gal and Cipolla, "Multi-task learning using uncertainty to
weigh losses", CVPR 2018).

Follows mtan/LibMTL's regression form ``loss = sum_k L_k / (2 exp(s_k)) + s_k / 2`` with learnable
log-variances ``s_k = log sigma_k^2`` initialised to -0.5; Kendall's classification form (1/sigma^2,
no 1/2) is not used, as in those implementations.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from mtlpose.weighting.base import StepContext, Weighting, check_range


class UW(Weighting):
    """Uncertainty weighting with learnable per-task log-variances.

    Scale: weight ``1 / (2 exp(s_k))`` (0.82 at the default init), no normalisation; at the
    stationary point ``s_k = log L_k`` the weight is ``1 / (2 L_k)``, so the weighted total is T/2
    plus the log terms (and can be negative). ``log_var`` is an ``nn.Parameter`` trained by the
    model's optimiser in its own group (``param_lr``, no weight decay: decay would pull the
    variances to 1). With one task the loss is ``L`` itself (weight 1, no parameter used).

    Args:
        init_log_var: initial ``s_k`` (-0.5 as mtan and LibMTL; nash-mtl uses 0).
        param_lr: learning rate of ``log_var``; None uses the model's.
    """

    def __init__(self, *, init_log_var: float, param_lr: float | None) -> None:
        super().__init__()
        if param_lr is not None:
            check_range("param_lr", param_lr, low=0, open_low=True)
        self.init_log_var = init_log_var
        self.param_lr = param_lr

    def setup(self, task_codes: Sequence[str]) -> None:
        super().setup(task_codes)
        self.log_var = nn.Parameter(torch.full((self.num_tasks,), float(self.init_log_var)))

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        if losses.shape[0] == 1:
            return self.sum_backward(losses, ctx)
        weights = 0.5 * torch.exp(-self.log_var)
        ctx.backward((weights * losses + 0.5 * self.log_var).sum())
        return weights.detach().to(losses.dtype)
