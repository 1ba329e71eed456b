"""DWA: weights from the previous two epochs' mean unweighted losses, fixed within an epoch."""

import math

import torch

from mtlpose.weighting.base import StepContext
from mtlpose.weighting.dwa import DWA


def _step(strategy, losses):
    losses = torch.tensor(losses, requires_grad=True)
    w = strategy.backward(
        losses, StepContext(backward=lambda loss, **kw: loss.backward(**kw), shared_params=[])
    )
    return w, losses.grad


def _expected(prev2, prev, temp):
    e = [math.exp(b / a / temp) for a, b in zip(prev2, prev, strict=True)]
    return torch.tensor([len(e) * x / sum(e) for x in e])


def test_value_weights_for_given_epoch_means():
    strategy = DWA(temperature=2.0)
    strategy.setup(["P", "H", "B"])
    means = [[1.0, 2.0, 4.0], [0.5, 2.0, 2.0], [0.4, 1.0, 1.8]]
    torch.testing.assert_close(_step(strategy, [1.0, 1.0, 1.0])[0], torch.ones(3))  # epoch 0
    strategy.on_train_epoch_end(0, torch.tensor(means[0]))
    torch.testing.assert_close(_step(strategy, [1.0, 1.0, 1.0])[0], torch.ones(3))  # epoch 1
    strategy.on_train_epoch_end(1, torch.tensor(means[1]))
    w2 = _expected(means[0], means[1], 2.0)  # r = (0.5, 1, 0.5): H gains weight
    for _ in range(3):  # fixed for the epoch
        w, grad = _step(strategy, [3.0, 1.0, 2.0])
        torch.testing.assert_close(w, w2)
        torch.testing.assert_close(grad, w2)
    assert w2[1] > w2[0] and math.isclose(w2.sum().item(), 3.0, rel_tol=1e-6)
    strategy.on_train_epoch_end(2, torch.tensor(means[2]))
    w3 = _step(strategy, [1.0, 1.0, 1.0])[0]
    torch.testing.assert_close(w3, _expected(means[1], means[2], 2.0))
    torch.testing.assert_close(w3.sum(), torch.tensor(3.0))


def test_value_temperature():
    hot, cold = DWA(temperature=100.0), DWA(temperature=0.5)
    for s in (hot, cold):
        s.setup(["P", "H"])
        s.on_train_epoch_end(0, torch.tensor([1.0, 1.0]))
        s.on_train_epoch_end(1, torch.tensor([0.5, 1.5]))
    w_hot, w_cold = _step(hot, [1.0, 1.0])[0], _step(cold, [1.0, 1.0])[0]
    assert (w_hot - 1).abs().max() < 0.01
    torch.testing.assert_close(w_cold, _expected([1.0, 1.0], [0.5, 1.5], 0.5))


def test_wart_non_positive_loss_falls_back_to_equal_weights():
    strategy = DWA(temperature=2.0)
    strategy.setup(["P", "H"])
    strategy.on_train_epoch_end(0, torch.tensor([0.0, 1.0]))
    strategy.on_train_epoch_end(1, torch.tensor([0.5, 1.0]))
    torch.testing.assert_close(_step(strategy, [1.0, 1.0])[0], torch.ones(2))
