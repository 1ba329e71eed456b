"""GradNorm: positive weights summing to T that move to the balance ``w_k ||g_k|| ∝ r_k^alpha``."""

import pytest
import torch
from torch import nn

from mtlpose.weighting.base import StepContext
from mtlpose.weighting.gradnorm import GradNorm


class _Linear:
    """Losses ``L_k = <W, x_k> + b_k`` with ``W = 0``: values ``b_k``, gradient norms ``||x_k||``."""

    def __init__(self, norms):
        self.w = nn.Parameter(torch.zeros(len(norms)))
        self.x = torch.diag(torch.tensor(norms))
        self.decoy = nn.Parameter(torch.zeros(len(norms)))

    def step(self, strategy, values, scale=1.0, step=0):
        losses = self.x @ self.w + 100.0 * (self.x @ self.decoy) + torch.tensor(values)
        ctx = StepContext(
            backward=lambda loss, **kw: (loss * scale).backward(**kw),
            shared_params=[self.decoy, self.w],
            last_shared_params=[self.w],
            grad_scale=scale,
            step=step,
        )
        return strategy.backward(losses, ctx)


def _strategy(num_tasks, alpha=1.5, initial_loss="first_step", update_every=1):
    s = GradNorm(alpha=alpha, lr=0.025, initial_loss=initial_loss, update_every=update_every)
    s.setup("PHBS"[:num_tasks])
    return s


def test_value_slower_task_gains_weight_towards_balance():
    net, strategy = _Linear([1.0, 1.0]), _strategy(2)
    net.step(strategy, [1.0, 1.0])  # L(0)
    ws = torch.stack([net.step(strategy, [0.9, 0.3]) for _ in range(400)])
    assert (ws > 0).all()
    torch.testing.assert_close(ws.sum(1), torch.full((400,), 2.0))
    assert ws[1, 0] > ws[0, 0] > 1.0 - 1e-6  # P (0.9 of L(0)) learns slower than H (0.3)
    # Equal unit norms: mean G = mean w = 1, targets t = r^alpha; sum_k |w_k - t_k| under w_0 + w_1 = 2
    # is minimal (and flat) for w_0 in [2 - t_1, t_0].
    t = (torch.tensor([0.9, 0.3]) / 0.6) ** 1.5
    assert 2 - t[1] - 0.03 <= ws[-50:, 0].min() and ws[-50:, 0].max() <= t[0] + 0.03


def test_value_equal_rates_balance_gradient_norms():
    """Equal training rates: ``w_k ||g_k||`` equalises, on the last shared layer only (not the decoy)."""
    net, strategy = _Linear([1.0, 3.0]), _strategy(2)
    net.step(strategy, [2.0, 0.5])
    ws = torch.stack([net.step(strategy, [1.0, 0.25]) for _ in range(400)])
    torch.testing.assert_close(ws[-50:].mean(0), torch.tensor([1.5, 0.5]), atol=0.03, rtol=0)


def test_value_positive_under_extreme_imbalance():
    net, strategy = _Linear([1e-4, 1e4, 1.0]), _strategy(3)
    net.step(strategy, [1.0, 1.0, 1.0])
    for _ in range(1000):
        w = net.step(strategy, [1.0, 1e-3, 0.5])
    assert (w > 0).all() and torch.isfinite(w).all()
    torch.testing.assert_close(w.sum(), torch.tensor(3.0))


def test_value_norms_are_unscaled():
    net = _Linear([2.0, 5.0])
    losses = net.x @ net.w + torch.tensor([1.0, 1.0])
    for scale in (1.0, 2.0**16):
        torch.testing.assert_close(GradNorm._grad_norms(losses, [net.w], scale), torch.tensor([2.0, 5.0]))


def test_value_weighted_backward():
    net, strategy = _Linear([1.0, 1.0]), _strategy(2)
    net.step(strategy, [1.0, 1.0])
    for _ in range(20):
        net.w.grad = None
        net.decoy.grad = None
        w = net.step(strategy, [0.8, 0.2])
    torch.testing.assert_close(net.w.grad, w)  # grad of sum_k w_k L_k at weights w


def test_convention_epoch_mean_initial_loss():
    net, strategy = _Linear([1.0, 1.0]), _strategy(2, initial_loss="epoch_mean")
    for _ in range(5):
        torch.testing.assert_close(net.step(strategy, [0.9, 0.3]), torch.ones(2))  # epoch 0: EW
    strategy.on_train_epoch_end(0, torch.tensor([2.0, 1.0]))
    torch.testing.assert_close(strategy.initial_losses, torch.tensor([2.0, 1.0]))
    net.step(strategy, [1.0, 1.0])
    w = net.step(strategy, [1.0, 1.0])
    assert w[1] > w[0]  # H at 1/1 of its L(0) is slower than P at 1/2


def test_value_update_every():
    net, strategy = _Linear([1.0, 1.0]), _strategy(2, update_every=3)
    ws = torch.stack([net.step(strategy, [1.0, 1.0] if i == 0 else [0.9, 0.3], step=i) for i in range(10)])
    changed = [i for i in range(1, 10) if not torch.equal(ws[i], ws[i - 1])]
    # Updates on steps 0, 3, 6, 9; step 0 (at L(0), balanced) leaves them at 1.
    assert changed == [4, 7]
    assert strategy.logits.steps.item() == 4  # steps 0, 3, 6, 9


def test_wart_invalid_arguments():
    with pytest.raises(ValueError):
        GradNorm(alpha=1.5, lr=0.025, initial_loss="first_batch", update_every=1)
    with pytest.raises(ValueError):
        GradNorm(alpha=1.5, lr=0.025, initial_loss="first_step", update_every=0)
