"""IMTL-G on fixed gradient matrices: equal projections on the unit task gradients, weights sum T."""

import torch

from mtlpose.weighting.imtl_g import IMTLG


def _imtl(num_tasks):
    s = IMTLG()
    s.setup("PHBS"[:num_tasks])
    return s


def test_value_equal_projections():
    gen = torch.Generator().manual_seed(0)
    for num_tasks in (2, 3, 4):
        j = torch.randn(num_tasks, 12, generator=gen) * torch.rand(num_tasks, 1, generator=gen) * 10
        w = _imtl(num_tasks).weigh(j, torch.ones(num_tasks))
        proj = (j @ (w @ j)) / j.norm(dim=1)
        torch.testing.assert_close(proj, proj.mean().expand(num_tasks), rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(w.sum(), torch.tensor(float(num_tasks)))


def test_value_orthogonal_equal_norms_is_ew():
    j = torch.eye(3, 5) * 2.0
    torch.testing.assert_close(_imtl(3).weigh(j, torch.ones(3)), torch.ones(3))


def test_value_paper_formula_two_tasks():
    """Paper: alpha_2 = <g1, u1 - u2> / <g1 - g2, u1 - u2>, alpha_1 = 1 - alpha_2 (times T here)."""
    g1, g2 = torch.tensor([3.0, 1.0]), torch.tensor([-1.0, 2.0])
    u = g1 / g1.norm() - g2 / g2.norm()
    a2 = (g1 @ u) / ((g1 - g2) @ u)
    w = _imtl(2).weigh(torch.stack([g1, g2]), torch.ones(2))
    torch.testing.assert_close(w, 2 * torch.stack([1 - a2, a2]))


def test_wart_parallel_gradients_stay_finite():
    j = torch.tensor([[1.0, 2.0], [2.0, 4.0], [0.0, 0.0]])
    assert torch.isfinite(_imtl(3).weigh(j, torch.ones(3))).all()
    torch.testing.assert_close(_imtl(2).weigh(torch.zeros(2, 4), torch.ones(2)), torch.ones(2))
