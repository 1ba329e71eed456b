"""IMTL-G: impartial multi-task learning, gradient part (Liu et al., "Towards impartial multi-task
learning", ICLR 2021).

The update ``d = sum_k alpha_k g_k`` has equal projections on every unit task gradient,
``<d, g_k / ||g_k||>`` the same for all ``k``. In closed form (as torchjd's ``IMTLG``)
``alpha ∝ G^+ diag(G)^(1/2)`` with ``G = J J^T``, which equals the paper's
``alpha_{2..T} = g_1 U^T (D U^T)^-1`` when ``G`` is invertible and, through the pseudo-inverse, stays
defined when gradients are parallel (where the paper's inverse is singular).
Deviations: ``sum alpha = T`` instead of 1 (EW's sum scale); the loss-scale part IMTL-L is not
included.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mtlpose.weighting.base import GradientWeighting, gram


class IMTLG(GradientWeighting):
    """IMTL-G on the shared parameters; heads get their own unweighted gradients.

    Scale: the weights sum to T (T x the paper's), so orthogonal gradients of equal norm give
    weights 1 (EW). Weights 1 are used when the system is degenerate (all gradients zero).
    Cost: T backward passes per step.
    """

    def weigh(self, grads: Tensor, losses: Tensor) -> Tensor:
        g = gram(grads)
        alpha = torch.linalg.pinv(g, hermitian=True) @ g.diagonal().clamp_min(0).sqrt()
        total = alpha.sum()
        if not torch.isfinite(alpha).all() or total.abs() < 1e-12:
            return torch.ones(g.shape[0])
        return (g.shape[0] * alpha / total).float()
