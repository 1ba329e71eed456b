"""CAGrad: conflict-averse gradient descent (Liu et al., NeurIPS 2021).

Finds the update ``d`` in the ball ``||d - g0|| <= c ||g0||`` around the mean gradient ``g0`` that
maximises the worst task improvement ``min_k <g_k, d>``. Follows LibMTL's ``CAGrad``: the dual
``min_{w in simplex} g_w^T g0 + c ||g0|| ||g_w||`` is solved with scipy's SLSQP (start 1/T) on the
Gram matrix, ``d = g0 + c ||g0|| / ||g_w|| g_w``, then rescaled (``rescale`` 0: none, 1:
``/(1 + c^2)`` (default), 2: ``/(1 + c)``).
Deviation: the update is multiplied by T (EW's sum scale, as nash-mtl's CAGrad does).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import minimize
from torch import Tensor

from mtlpose.weighting.base import GradientWeighting, check_range, gram


def cagrad_weights(g: np.ndarray, c: float) -> np.ndarray:
    """Weights of the unrescaled, mean-scaled CAGrad update ``d = sum_k w_k g_k``.

    Args:
        g: (T, T) Gram matrix of the task gradients.
        c: radius of the ball relative to ``||g0||`` (the paper's c).

    Returns:
        (T,) weights ``1/T + c ||g0|| / ||g_w|| * w``.
    """
    num = g.shape[0]
    mean_w = np.full(num, 1.0 / num)
    radius = c * np.sqrt(g.mean() + 1e-8) + 1e-8

    def objective(w: np.ndarray) -> float:
        return float(w @ g @ mean_w + radius * np.sqrt(w @ g @ w + 1e-8))

    res = minimize(
        objective,
        mean_w,
        bounds=[(0.0, 1.0)] * num,
        constraints={"type": "eq", "fun": lambda w: 1.0 - w.sum()},
        method="SLSQP",
    )
    w = res.x
    return mean_w + radius / (np.sqrt(max(w @ g @ w, 0.0)) + 1e-8) * w


class CAGrad(GradientWeighting):
    """CAGrad on the shared parameters; heads get their own unweighted gradients.

    Scale: T x LibMTL's (mean-scaled) update, so with identical task gradients and ``rescale: 2``
    the weights are 1 (EW). Cost: T backward passes plus a small CPU solve (SLSQP over T weights)
    per step.

    Args:
        c: the paper's c (``calpha`` in LibMTL), 0.5 by default; 0 gives the mean gradient.
        rescale: 0, 1 or 2, see the module docstring.
    """

    def __init__(self, *, c: float, rescale: int) -> None:
        super().__init__()
        check_range("c", c, low=0)
        if rescale not in (0, 1, 2):
            raise ValueError(f"weighting.rescale must be 0, 1 or 2, got {rescale}")
        self.c, self.rescale = c, rescale

    def weigh(self, grads: Tensor, losses: Tensor) -> Tensor:
        weights = cagrad_weights(gram(grads).numpy(), self.c)
        divisor = {0: 1.0, 1: 1.0 + self.c**2, 2: 1.0 + self.c}[self.rescale]
        return torch.from_numpy(weights * len(weights) / divisor).float()
