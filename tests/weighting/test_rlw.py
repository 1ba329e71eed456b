"""RLW: softmax of a standard-normal draw each step, from the strategy's own seeded generator."""

import random

import torch
from scipy import stats

from mtlpose.weighting.base import StepContext
from mtlpose.weighting.rlw import RLW


def _draws(strategy, steps, num_tasks=3):
    strategy.setup("PHB"[:num_tasks])
    out = []
    for _ in range(steps):
        losses = torch.rand(num_tasks, requires_grad=True)
        out.append(
            strategy.backward(
                losses, StepContext(backward=lambda loss, **kw: loss.backward(**kw), shared_params=[])
            )
        )
    return torch.stack(out)


def test_value_weights_are_a_softmax_of_standard_normals():
    """Positive weights summing to 1 whose log-ratios behave as differences of independent N(0, 1).

    For ``w = softmax(eps)``, ``log w_i - log w_j = eps_i - eps_j``: over many steps each such
    difference is N(0, 2), two differences sharing ``eps_0`` have covariance 1, and consecutive
    steps are uncorrelated. Thresholds are about five standard errors (the draws are seeded).
    """
    n = 4000
    w = _draws(RLW(seed=11), n, num_tasks=3).double()
    assert (w > 0).all()
    torch.testing.assert_close(w.sum(1), torch.ones(n, dtype=w.dtype))
    d = torch.stack([w[:, 0].log() - w[:, 1].log(), w[:, 0].log() - w[:, 2].log()], 1)  # (n, 2)
    se = (2.0 / n) ** 0.5
    assert d.mean(0).abs().max() < 5 * se
    cov = torch.cov(d.T)
    expected = torch.tensor([[2.0, 1.0], [1.0, 2.0]], dtype=cov.dtype)
    torch.testing.assert_close(cov, expected, atol=0.25, rtol=0)
    assert stats.kstest(d[:, 0].numpy(), stats.norm(scale=2.0**0.5).cdf).pvalue > 1e-3
    lag = torch.corrcoef(torch.stack([d[1:, 0], d[:-1, 0]]))[0, 1]
    assert lag.abs() < 5 / n**0.5


def test_value_changes_every_step_and_is_reproducible():
    w = _draws(RLW(seed=3), 10)
    assert all(not torch.allclose(w[i], w[i + 1]) for i in range(9))
    torch.testing.assert_close(_draws(RLW(seed=3), 10), w)
    assert not torch.allclose(_draws(RLW(seed=4), 10), w)


def test_value_independent_of_global_rng():
    torch.manual_seed(0)
    random.seed(0)
    a = _draws(RLW(seed=1), 4)
    torch.manual_seed(123)
    random.seed(123)
    torch.rand(17)
    torch.testing.assert_close(_draws(RLW(seed=1), 4), a)


def test_value_backward_uses_the_returned_weights():
    strategy = RLW(seed=0)
    strategy.setup(["P", "H"])
    losses = torch.tensor([2.0, 5.0], requires_grad=True)
    w = strategy.backward(
        losses, StepContext(backward=lambda loss, **kw: loss.backward(**kw), shared_params=[])
    )
    torch.testing.assert_close(losses.grad, w)
