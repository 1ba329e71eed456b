"""UW: the log-variances' stationary point is ``s_k = log L_k`` (weight ``1 / (2 L_k)``)."""

import math

import torch

from mtlpose.weighting.base import StepContext
from mtlpose.weighting.uw import UW

_CTX = StepContext(backward=lambda loss, **kw: loss.backward(**kw), shared_params=[])


def test_value_weights_and_loss():
    s = UW(init_log_var=-0.5, param_lr=0.025)
    s.setup(["P", "H"])
    losses = torch.tensor([2.0, 0.5], requires_grad=True)
    w = s.backward(losses, _CTX)
    torch.testing.assert_close(w, torch.full((2,), 0.5 * math.exp(0.5)))
    torch.testing.assert_close(losses.grad, w)
    # d/ds [L e^-s / 2 + s / 2] = (1 - L e^-s) / 2
    torch.testing.assert_close(s.log_var.grad, 0.5 * (1 - torch.tensor([2.0, 0.5]) * math.exp(0.5)))


def test_value_stationary_point():
    losses = torch.tensor([0.2, 3.0, 40.0])
    s = UW(init_log_var=-0.5, param_lr=0.05)
    s.setup(["P", "H", "B"])
    s.log_var.data.copy_(losses.log())
    s.backward(losses.clone().requires_grad_(), _CTX)
    torch.testing.assert_close(s.log_var.grad, torch.zeros(3), atol=1e-6, rtol=0)

    s = UW(init_log_var=-0.5, param_lr=0.05)
    s.setup(["P", "H", "B"])
    opt = torch.optim.Adam(s.parameters(), lr=s.param_lr)
    for _ in range(1500):
        opt.zero_grad()
        w = s.backward(losses.clone().requires_grad_(), _CTX)
        opt.step()
    torch.testing.assert_close(s.log_var.detach(), losses.log(), atol=0.02, rtol=0)
    torch.testing.assert_close(w, 0.5 / losses, rtol=0.03, atol=0)
