"""FAMO: weights ``z_k / (c D_k)`` and the logit update from the log-loss decrease after the step."""

import pytest
import torch
from torch import nn

from mtlpose.weighting.base import StepContext
from mtlpose.weighting.famo import FAMO


def _famo(num_tasks=2, lr=0.025, wd=0.001):
    s = FAMO(lr=lr, weight_decay=wd, min_loss=0.0)
    s.setup("PHBS"[:num_tasks])
    return s


def test_value_initial_weights_inverse_loss():
    s = _famo()
    losses = torch.tensor([1.0, 4.0], requires_grad=True)
    w = s.backward(losses, StepContext(backward=lambda loss, **kw: loss.backward(**kw), shared_params=[]))
    torch.testing.assert_close(w, torch.tensor([0.8, 0.2]))
    torch.testing.assert_close(w.sum(), torch.tensor(1.0))


def test_value_gradient_equals_paper_loss():
    """The weighted backward gives the gradient of ``sum_k z_k log D_k / c`` (c held constant)."""
    s = _famo(3)
    s.logits.value.copy_(torch.tensor([0.3, -0.2, 0.5]))
    p = nn.Parameter(torch.tensor([0.7, 1.3, 0.4]))

    def losses():
        return torch.stack([p[0] ** 2 + 0.1, (p[1] - 2) ** 2, p[2].exp()])

    s.backward(losses(), StepContext(backward=lambda loss, **kw: loss.backward(**kw), shared_params=[p]))
    got = p.grad.clone()
    p.grad = None
    z = torch.softmax(s.logits.value, 0)
    d = losses() + 1e-8
    c = (z / d).sum().detach()
    ((z * d.log()).sum() / c).backward()
    torch.testing.assert_close(got, p.grad)


def test_value_logit_update():
    """After the step: one Adam step along ``(dz/dxi)^T delta``; the faster task loses weight."""
    s = _famo(2, lr=0.1, wd=0.01)
    old, new = torch.tensor([1.0, 2.0]), torch.tensor([0.5, 1.9])  # P improves faster
    ctx = StepContext(backward=None, shared_params=[], recompute_losses=lambda: new)
    s.on_after_optimizer_step(old, ctx)

    xi = nn.Parameter(torch.zeros(2))
    opt = torch.optim.Adam([xi], lr=0.1, weight_decay=0.01)
    torch.autograd.backward(torch.softmax(xi, 0), old.log() - new.log())
    opt.step()
    torch.testing.assert_close(s.logits.value, xi.detach())
    z = torch.softmax(s.logits.value, 0)
    assert z[0] < z[1]


def test_wart_needs_recompute_losses():
    s = _famo()
    with pytest.raises(RuntimeError):
        s.on_after_optimizer_step(torch.ones(2), StepContext(backward=None, shared_params=[]))
