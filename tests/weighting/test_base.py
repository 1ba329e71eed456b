"""The gradient helpers and the logit optimiser shared by strategies."""

import torch
from torch import nn

from mtlpose.weighting.base import AdamLogits, GradientWeighting, StepContext, Weighting, gram


def _two_task_net():
    torch.manual_seed(0)
    trunk = nn.Linear(3, 4)
    heads = nn.ModuleList([nn.Linear(4, 1), nn.Linear(4, 1)])
    x = torch.randn(5, 3)
    z = torch.tanh(trunk(x))
    losses = torch.stack([(h(z) ** 2).mean() for h in heads]) * torch.tensor([1.0, 3.0])
    return trunk, heads, losses


def _ctx(params, scale=1.0):
    return StepContext(
        backward=lambda loss, **kw: (loss * scale).backward(**kw), shared_params=params, grad_scale=scale
    )


def test_value_per_task_backward_matches_autograd():
    trunk, heads, losses = _two_task_net()
    shared = list(trunk.parameters())
    expected = Weighting.task_gradients(losses, shared)
    head_expected = [
        torch.autograd.grad(losses[k], list(heads[k].parameters()), retain_graph=True) for k in range(2)
    ]
    grads = Weighting.per_task_backward(losses, _ctx(shared, scale=256.0))
    torch.testing.assert_close(grads, expected)
    assert all(p.grad is None for p in shared)
    for k in range(2):
        for p, g in zip(heads[k].parameters(), head_expected[k], strict=True):
            # Heads keep their own task's gradient at weight 1 (times the loss scale, as AMP leaves it).
            torch.testing.assert_close(p.grad, 256.0 * g)


def test_value_write_gradient_slices_and_scale():
    a, b = nn.Parameter(torch.zeros(2, 2)), nn.Parameter(torch.zeros(3))
    d = torch.arange(7.0)
    Weighting.write_gradient(d, [a, b], grad_scale=2.0)
    torch.testing.assert_close(a.grad, 2.0 * d[:4].view(2, 2))
    torch.testing.assert_close(b.grad, 2.0 * d[4:])


class _Fixed(GradientWeighting):
    def weigh(self, grads, losses):
        return torch.tensor([0.25, 2.0])


def test_value_gradient_weighting_writes_weighted_sum():
    trunk, heads, losses = _two_task_net()
    shared = list(trunk.parameters())
    jac = Weighting.task_gradients(losses, shared)
    strategy = _Fixed()
    strategy.setup(["P", "H"])
    weights = strategy.backward(losses, _ctx(shared, scale=8.0))
    torch.testing.assert_close(weights, torch.tensor([0.25, 2.0]))
    written = torch.cat([p.grad.reshape(-1) for p in shared])
    torch.testing.assert_close(written, 8.0 * (0.25 * jac[0] + 2.0 * jac[1]))


def test_value_gram():
    j = torch.tensor([[1.0, 2.0, 0.0], [0.0, -1.0, 3.0]])
    torch.testing.assert_close(gram(j), torch.tensor([[5.0, -2.0], [-2.0, 10.0]], dtype=torch.float64))


def test_value_adam_logits_matches_torch_adam():
    gen = torch.Generator().manual_seed(0)
    ours = AdamLogits(3, lr=0.05, weight_decay=0.01)
    ref = nn.Parameter(torch.zeros(3))
    opt = torch.optim.Adam([ref], lr=0.05, weight_decay=0.01)
    for _ in range(20):
        g = torch.randn(3, generator=gen)
        ours.step(g)
        ref.grad = g.clone()
        opt.step()
    torch.testing.assert_close(ours.value, ref.detach())
    assert ours.steps.item() == 20


def test_per_task_gradients_and_head_gradients_are_averaged_in_one_collective(monkeypatch):
    """Under DDP a gradient strategy's per-task rows and the heads' gradients (which bypassed DDP's
    reducer) are averaged over the ranks in one collective a step, not one a parameter, and written
    back in each gradient's own memory layout."""
    from mtlpose.weighting import base

    calls = []

    def halve(t):  # stands for the mean over two ranks whose other rank holds zeros
        calls.append(t.numel())
        return t / 2

    monkeypatch.setattr(base, "world_size", lambda: 2)
    monkeypatch.setattr(base, "all_mean", halve)
    rows = torch.randn(3, 10)
    heads = [
        nn.Parameter(torch.randn(4, 3, 3, 3).to(memory_format=torch.channels_last)),
        nn.Parameter(torch.randn(5)),
    ]
    grads = [torch.randn_like(p) for p in heads]
    for p, g in zip(heads, grads, strict=True):
        p.grad = g.clone()
    mean = base.mean_over_ranks(rows, heads)
    assert calls == [30 + 108 + 5]
    assert torch.allclose(mean, rows / 2)
    for p, g in zip(heads, grads, strict=True):
        assert torch.allclose(p.grad, g / 2)
    assert heads[0].grad.is_contiguous(memory_format=torch.channels_last)
