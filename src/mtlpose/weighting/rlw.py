"""RLW: random loss weighting (Lin et al., "Reasonable effectiveness of random weighting", TMLR 2022).

Follows LibMTL's ``RLW``: every step a fresh draw ``eps ~ N(0, I_T)``, weights ``softmax(eps)``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mtlpose.weighting.base import StepContext, Weighting


class RLW(Weighting):
    """Random loss weighting: ``loss = sum_k softmax(eps)_k L_k`` with ``eps`` drawn each step.

    Scale: the weights sum to 1 (the paper's convention), i.e. 1/T of EW's sum on average.
    The draws come from the strategy's own CPU generator, seeded from ``seed`` and saved in the
    checkpoint, so a run (and a resumed run) sees the same sequence whatever else consumes the
    global RNG. With one task the weight is 1 and nothing is drawn.

    Args:
        seed: seed of the strategy's generator (the run's global seed in the yaml).
    """

    def __init__(self, *, seed: int) -> None:
        super().__init__()
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        if losses.shape[0] == 1:
            return self.sum_backward(losses, ctx)
        eps = torch.randn(losses.shape[0], generator=self.generator)
        weights = torch.softmax(eps, dim=0).to(losses)
        ctx.backward((weights * losses).sum())
        return weights

    def get_extra_state(self) -> dict:
        return {"generator": self.generator.get_state()}

    def set_extra_state(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
