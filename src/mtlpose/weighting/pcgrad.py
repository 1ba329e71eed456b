"""PCGrad: projecting conflicting gradients (Yu et al., "Gradient surgery for multi-task learning",
NeurIPS 2020).

Follows LibMTL's ``PCGrad``: for each task ``i``, in a fresh random order over all tasks ``j``, if
``<pc_i, g_j> < 0`` then ``pc_i -= <pc_i, g_j> / ||g_j||^2 g_j``; the update is ``sum_i pc_i``.
Computed on the Gram matrix: each ``pc_i`` is tracked as coefficients over the ``g_k`` (so the
update's weights are exact and the surgery costs O(T^3), not O(T^2 P)).
Deviation: the order comes from the strategy's own seeded ``torch.Generator`` (checkpointed), not
Python's ``random``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mtlpose.weighting.base import GradientWeighting, gram


class PCGrad(GradientWeighting):
    """Gradient surgery on the shared parameters; heads get their own unweighted gradients.

    Scale: sum of the projected gradients (LibMTL's default), so without conflicts the weights
    are 1 (EW). Cost: T backward passes per step.

    Args:
        seed: seed of the generator that draws the projection orders.
    """

    def __init__(self, *, seed: int) -> None:
        super().__init__()
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)

    def weigh(self, grads: Tensor, losses: Tensor) -> Tensor:
        g = gram(grads)
        num = g.shape[0]
        coef = torch.eye(num, dtype=g.dtype)
        for i in range(num):
            for j in torch.randperm(num, generator=self.generator).tolist():
                dot = coef[i] @ g[:, j]
                if dot < 0:
                    coef[i, j] -= dot / g[j, j]
        return coef.sum(0).float()

    def get_extra_state(self) -> dict:
        return {"generator": self.generator.get_state()}

    def set_extra_state(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
