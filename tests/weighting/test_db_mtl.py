"""DB-MTL against its formula: log-loss gradients, moving average beta / t^sigma, max-norm scaling."""

import pytest
import torch
from torch import nn

from mtlpose.weighting.base import StepContext
from mtlpose.weighting.db_mtl import DBMTL

A = torch.tensor([[1.0, 0.0, 2.0], [0.5, -1.0, 0.0], [0.0, 3.0, 1.0]])


def _step(strategy, p, c, as_training=True):
    """Losses L_k = (a_k . p)^2 + c_k; returns the written shared gradient and the weights. With
    ``as_training`` the context is the one ``MTLModule.training_step`` builds: the unstacked loss
    terms and their stack (a pass from a term walks that task alone)."""
    p.grad = None
    terms = [(a @ p) ** 2 + ck for a, ck in zip(A, c, strict=True)]
    losses = torch.stack(terms)
    extra = {"loss_terms": terms, "losses": losses} if as_training else {}
    ctx = StepContext(backward=lambda loss, **kw: loss.backward(**kw), shared_params=[p], params=[p], **extra)
    w = strategy.backward(losses, ctx)
    return p.grad.clone(), w


def _log_grads(p, c):
    u = A @ p.detach()
    return 2 * u[:, None] * A / (u**2 + c)[:, None]  # grad of log L_k, one row per task


@pytest.mark.parametrize("as_training", [True, False], ids=["training_context", "bare_context"])
def test_value_matches_the_formula_over_steps(as_training):
    beta, sigma = 0.9, 0.5
    s = DBMTL(beta=beta, beta_sigma=sigma, eps=0.0)
    s.setup("PHB")
    p = nn.Parameter(torch.tensor([0.3, -0.2, 0.5]))
    m = torch.zeros(3, 3)
    for t, c in enumerate((torch.tensor([1.0, 2.0, 0.5]), torch.tensor([0.2, 1.0, 4.0])), start=1):
        g = _log_grads(p, c)
        m = g + beta / t**sigma * (m - g)
        norms = m.norm(dim=1)
        expect_w = norms.max() / norms
        grad, w = _step(s, p, c, as_training)
        torch.testing.assert_close(w, expect_w, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(grad, expect_w @ m, rtol=1e-5, atol=1e-6)
        # every task's scaled average has the largest one's norm
        torch.testing.assert_close((w[:, None] * m).norm(dim=1), norms.max().expand(3), rtol=1e-5, atol=1e-6)
    assert s.steps == 2


def test_wart_first_step_is_one_minus_beta_of_the_gradient():
    s = DBMTL(beta=0.9, beta_sigma=0.5, eps=0.0)
    s.setup("PH")
    p = nn.Parameter(torch.tensor([0.3, -0.2, 0.5]))
    A2 = A[:2]
    p.grad = None
    losses = (A2 @ p) ** 2 + 1.0
    s.backward(
        losses, StepContext(backward=lambda loss, **kw: loss.backward(**kw), shared_params=[p], params=[p])
    )
    torch.testing.assert_close(
        s.average, 0.1 * (2 * (A2 @ p.detach())[:, None] * A2 / losses.detach()[:, None])
    )


def test_bad_beta():
    with pytest.raises(ValueError, match="beta"):
        DBMTL(beta=1.0, beta_sigma=0.5)
