"""Nash-MTL: multi-task learning as a bargaining game (Navon et al., ICML 2022).

The shared update ``d = sum_k alpha_k g_k`` is the Nash bargaining solution: ``alpha > 0`` with
``(G alpha)_k = 1 / alpha_k`` for every task, ``G = J J^T``, i.e. each task's utility ``<d, g_k>``
is inversely proportional to its weight. That ``alpha`` is the minimiser of the strictly convex
``f(alpha) = 1/2 alpha^T G alpha - sum_k log alpha_k`` (its gradient is ``G alpha - 1 / alpha``),
found here by damped Newton steps that keep ``alpha`` positive; the paper solves a sequence of
convex programs with cvxpy instead. Scale: the official code's. It divides ``G`` by its Frobenius
norm ``n`` only to condition its solver (its constraint multiplies ``n`` back in), so ``alpha``
solves the system on the raw ``G``: here the normalised system is solved and ``alpha / sqrt(n)``
returned, so ``||d||^2 = alpha^T G alpha = T``. As in the official code the heads are weighted by
``alpha`` too (``sum_k alpha_k L_k`` is what it back-propagates).

Deviations: a task whose gradient is zero gets weight 0 and is left out of the system (the official
code's solver fails there and silently keeps the previous weights). The official code clips the
shared gradient to norm ``max_norm = 1``; here the module's ``grad_clip`` (1.0) clips the norm of
every parameter's gradient, heads included, as for every strategy. A context without
``task_params`` (a bare one, outside training) leaves the heads unweighted.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mtlpose.weighting.base import GradientWeighting, StepContext, check_range, gram


def nash_weights(G: Tensor, *, tol: float = 1e-10, max_iter: int = 100) -> Tensor:
    """The positive solution of ``alpha * (G alpha) = 1`` for a (T, T) positive definite ``G``.

    Newton's method on ``f(alpha) = 1/2 alpha^T G alpha - sum log alpha`` with a backtracking line
    search that keeps ``alpha > 0``; started at ``1 / sqrt(diag G)`` (the solution when the
    gradients are orthogonal). Float64.
    """
    G = G.double()
    alpha = G.diagonal().clamp_min(1e-300).rsqrt()

    def f(a: Tensor) -> Tensor:
        return 0.5 * a @ G @ a - torch.log(a).sum()

    for _ in range(max_iter):
        grad = G @ alpha - 1 / alpha
        if (alpha * grad).abs().max() < tol:  # scale-free residual: alpha * (G alpha) - 1
            break
        step = torch.linalg.solve(G + torch.diag(alpha**-2), grad)
        t, f0, slope = 1.0, f(alpha), grad @ step
        while t > 1e-12:
            cand = alpha - t * step
            if (cand > 0).all() and f(cand) <= f0 - 0.25 * t * slope:
                break
            t *= 0.5
        alpha = alpha - t * step
    return alpha


class NashMTL(GradientWeighting):
    """Nash-MTL on the shared parameters, the heads weighted by the same ``alpha``.

    Scale: the official code's: ``alpha`` solves ``alpha * (G alpha) = 1`` on the raw Gram, so T
    orthogonal gradients get weights ``1 / ||g_k||`` and ``||d||^2 = T``. Weights 1 when every
    gradient is zero. Cost: T backward passes and a T x T Newton solve per step.

    Args:
        eps: relative squared norm below which a task's gradient counts as zero.
    """

    def __init__(self, *, eps: float = 1e-12) -> None:
        super().__init__()
        check_range("eps", eps, low=0)
        self.eps = eps

    def weigh(self, grads: Tensor, losses: Tensor) -> Tensor:
        G = gram(grads)
        sq = G.diagonal()
        live = sq > self.eps * sq.max().clamp_min(1e-300)
        if not live.any() or not torch.isfinite(G).all():
            return torch.ones(G.shape[0])
        sub = G[live][:, live]
        norm = torch.linalg.matrix_norm(sub)
        alpha = torch.zeros(G.shape[0], dtype=torch.float64)
        alpha[live] = nash_weights(sub / norm) / norm.sqrt()  # conditioned, then the raw G's alpha
        return alpha.float()

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        weights = super().backward(losses, ctx)
        if losses.shape[0] > 1:
            for w, head in zip(weights.tolist(), ctx.task_params, strict=False):
                for p in head:
                    if p.grad is not None:
                        p.grad.mul_(w)
        return weights
