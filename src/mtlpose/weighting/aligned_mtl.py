"""Aligned-MTL (Senushkin et al., "Independent component alignment for multi-task learning",
CVPR 2023).

Follows LibMTL's ``AlignedMTL`` (scale mode "min"): eigendecompose ``G = J J^T = V L V^T``, drop
eigenvalues below ``lambda_max * T * eps``, ``B = sqrt(lambda_min) V L^(-1/2) V^T`` so that
``B G B = lambda_min I`` (the aligned gradients ``B J`` are orthogonal with equal norms), and the
update is ``d = 1^T B J``, i.e. weights ``alpha = B 1``. Uses ``torch.linalg.eigh`` (LibMTL's
``torch.symeig`` no longer exists).
"""

from __future__ import annotations

import torch
from torch import Tensor

from mtlpose.weighting.base import GradientWeighting, gram


def align_gram(g: Tensor, eps: float) -> Tensor:
    """The (T, T) aligning matrix ``B`` of a Gram matrix.

    Args:
        g: (T, T) symmetric positive semi-definite Gram matrix.
        eps: relative precision of the gradients (their dtype's ``finfo.eps``).

    Returns:
        (T, T) ``B`` with ``B g B = lambda_min I`` on the kept eigenspace (zero when ``g`` is 0).
    """
    lam, vec = torch.linalg.eigh(g)
    keep = lam > lam.max() * g.shape[0] * eps
    if not keep.any():
        return torch.zeros_like(g)
    lam, vec = lam[keep], vec[:, keep]
    return lam.min().sqrt() * (vec * lam.rsqrt()) @ vec.T


class AlignedMTL(GradientWeighting):
    """Aligned-MTL on the shared parameters; heads get their own unweighted gradients.

    Scale: LibMTL's (sum): orthogonal gradients of equal norm, or identical gradients, give
    weights 1 (EW); torchjd's ``AlignedMTL`` is 1/T of this. Weights 1 are used when all
    gradients are zero. Cost: T backward passes per step.
    """

    def weigh(self, grads: Tensor, losses: Tensor) -> Tensor:
        g = gram(grads)
        if not g.diagonal().any():
            return torch.ones(g.shape[0])
        return align_gram(g, torch.finfo(grads.dtype).eps).sum(0).float()
