"""Nash-MTL on fixed gradient matrices: the bargaining condition alpha * (G alpha) = 1 on the raw Gram
(the official code's scale), and the heads weighted by alpha through the context training builds."""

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
        assert (w > 0).all()
        torch.testing.assert_close(
            w * (G @ w), torch.ones(num_tasks, dtype=torch.float64), rtol=1e-5, atol=1e-5
        )


def test_value_orthogonal_gradients_weigh_inverse_norms():
    """G = diag(n^2): alpha_k = 1 / n_k, the update's squared norm T."""
    n = torch.tensor([1.0, 2.0, 5.0])
    w = _nash(3).weigh(torch.diag(n) @ torch.eye(3, 6), torch.ones(3))
    torch.testing.assert_close(w, 1 / n)
    torch.testing.assert_close(_nash(4).weigh(3.0 * torch.eye(4, 7), torch.ones(4)), torch.full((4,), 1 / 3))


def test_value_the_official_constraint_holds_at_the_solution():
    """The official program's constraint, -log(alpha_k n) - log((G/n) alpha)_k <= 0 with n = ||G||_F,
    is tight at its optimum: alpha_k (G alpha)_k = 1 on the raw G, whatever the gradients' scale."""
    gen = torch.Generator().manual_seed(1)
    j = 40.0 * torch.randn(3, 50, generator=gen, dtype=torch.float64)
    w = _nash(3).weigh(j.float(), torch.ones(3)).double()
    G = j @ j.T
    n = torch.linalg.matrix_norm(G)
    constraint = -torch.log(w * n) - torch.log((G / n) @ w)
    torch.testing.assert_close(constraint, torch.zeros(3, dtype=torch.float64), atol=1e-4, rtol=0)
    torch.testing.assert_close(w @ G @ w, torch.tensor(3.0, dtype=torch.float64), rtol=1e-4, atol=0)


def test_heads_are_weighted_by_alpha_in_the_context_training_builds():
    from torch import nn

    from mtlpose.weighting.base import StepContext

    shared = nn.Parameter(torch.tensor([0.5, -1.0, 2.0]))
    heads = [nn.Parameter(torch.tensor([1.5])), nn.Parameter(torch.tensor([-0.7]))]
    a = torch.tensor([[1.0, 0.0, 2.0], [0.0, 3.0, 1.0]])
    terms = [(a[k] @ shared) ** 2 * heads[k] ** 2 for k in range(2)]
    terms = [t.squeeze() for t in terms]
    losses = torch.stack(terms)
    ctx = StepContext(
        backward=lambda loss, **kw: loss.backward(**kw), shared_params=[shared], params=[shared, *heads],
        loss_terms=terms, losses=losses, task_params=[[h] for h in heads],
    )  # fmt: skip
    s = _nash(2)
    w = s.backward(losses, ctx)
    # the method's update, written out: alpha from the per-task shared gradients, d = J^T alpha,
    # head k's gradient alpha_k dL_k/dh_k
    u = (a @ shared.detach()).double()
    h = torch.stack([x.detach().squeeze() for x in heads]).double()
    J = 2 * (u * h**2)[:, None] * a.double()
    alpha = (
        nash_weights(J @ J.T / torch.linalg.matrix_norm(J @ J.T)) / torch.linalg.matrix_norm(J @ J.T).sqrt()
    )
    torch.testing.assert_close(w.double(), alpha, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(shared.grad.double(), alpha @ J, rtol=1e-5, atol=1e-6)
    for k in range(2):
        torch.testing.assert_close(
            heads[k].grad.double().squeeze(), alpha[k] * 2 * u[k] ** 2 * h[k], rtol=1e-5, atol=1e-6
        )


def test_value_the_update_is_scale_free_and_utilities_inverse_to_weights():
    """Gradients 1000x smaller get weights 1000x larger: the same update, of squared norm T."""
    j = torch.tensor([[3.0, 1.0, 0.0], [-1.0, 2.0, 0.5]])
    w = _nash(2).weigh(j, torch.ones(2))
    torch.testing.assert_close(_nash(2).weigh(1e-3 * j, torch.ones(2)), 1e3 * w)
    torch.testing.assert_close((w @ j).norm() ** 2, torch.tensor(2.0))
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
