"""Nash-MTL on fixed gradient matrices: the bargaining condition alpha * (G alpha) = 1 on G / ||G||_F."""

import torch

from mtlpose.weighting.nash_mtl import NashMTL, nash_weights


def _nash(num_tasks):
    s = NashMTL(eps=1e-12)
    s.setup("PHBS"[:num_tasks])
    return s


def test_value_bargaining_condition():
    gen = torch.Generator().manual_seed(0)
    for num_tasks in (2, 3, 4):
        j = torch.randn(num_tasks, 20, generator=gen, dtype=torch.float64)
        j = j * torch.rand(num_tasks, 1, generator=gen, dtype=torch.float64) * 10
        w = _nash(num_tasks).weigh(j, torch.ones(num_tasks)).double()
        G = j @ j.T
        G = G / torch.linalg.matrix_norm(G)
        assert (w > 0).all()
        torch.testing.assert_close(
            w * (G @ w), torch.ones(num_tasks, dtype=torch.float64), rtol=1e-5, atol=1e-5
        )


def test_value_orthogonal_gradients_weigh_inverse_norms():
    """G = diag(n^2): alpha_k = sqrt(||G||_F) / n_k; equal norms give T^(1/4)."""
    n = torch.tensor([1.0, 2.0, 5.0])
    w = _nash(3).weigh(torch.diag(n) @ torch.eye(3, 6), torch.ones(3))
    torch.testing.assert_close(w, (n**4).sum().sqrt().sqrt() / n)
    torch.testing.assert_close(
        _nash(4).weigh(3.0 * torch.eye(4, 7), torch.ones(4)), torch.full((4,), 4**0.25)
    )


def test_value_scale_free_and_utilities_inverse_to_weights():
    j = torch.tensor([[3.0, 1.0, 0.0], [-1.0, 2.0, 0.5]])
    w = _nash(2).weigh(j, torch.ones(2))
    torch.testing.assert_close(_nash(2).weigh(1e-3 * j, torch.ones(2)), w)
    d = w @ j
    utilities = j @ d
    torch.testing.assert_close(utilities * w, (utilities * w).mean().expand(2))


def test_newton_matches_a_generic_solver():
    from scipy.optimize import fsolve

    G = torch.tensor([[1.0, 0.3, -0.2], [0.3, 0.5, 0.1], [-0.2, 0.1, 0.8]], dtype=torch.float64)
    ours = nash_weights(G)
    ref = fsolve(lambda a: a * (G.numpy() @ a) - 1, x0=[1.0, 1.0, 1.0], xtol=1e-12)
    torch.testing.assert_close(ours, torch.from_numpy(ref), rtol=1e-8, atol=1e-8)


def test_wart_zero_gradient_task_gets_weight_zero():
    j = torch.tensor([[1.0, 2.0], [0.0, 0.0], [2.0, -1.0]])
    w = _nash(3).weigh(j, torch.ones(3))
    assert torch.isfinite(w).all() and w[1] == 0 and (w[[0, 2]] > 0).all()
    torch.testing.assert_close(_nash(2).weigh(torch.zeros(2, 4), torch.ones(2)), torch.ones(2))
