"""RLW: softmax of a standard-normal draw each step, from the strategy's own seeded generator."""

import random

import torch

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


def test_value_weights_are_softmax_of_seeded_normal():
    w = _draws(RLW(seed=7), 5)
    gen = torch.Generator().manual_seed(7)
    expected = torch.stack([torch.softmax(torch.randn(3, generator=gen), 0) for _ in range(5)])
    torch.testing.assert_close(w, expected)
    torch.testing.assert_close(w.sum(1), torch.ones(5))
    assert (w > 0).all()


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
