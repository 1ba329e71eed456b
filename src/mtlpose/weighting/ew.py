"""EW: equal weighting, the paper's default: ``loss = sum_k L_k`` (weights 1, sum convention)."""

from __future__ import annotations

import torch
from torch import Tensor

from mtlpose.weighting.base import StepContext, Weighting


class EW(Weighting):
    """Equal weighting. Scale: sum of the losses (weights 1), as in the paper and LibMTL's code."""

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        ctx.backward(losses.sum())
        return torch.ones_like(losses.detach())
