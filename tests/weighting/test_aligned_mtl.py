"""Aligned-MTL on fixed gradient matrices: ``B G B = lambda_min I``, EW scale without conflict."""

import torch

from mtlpose.weighting.aligned_mtl import AlignedMTL, align_gram


def _aligned(num_tasks):
    s = AlignedMTL()
    s.setup("PHBS"[:num_tasks])
    return s


def test_value_aligned_gradients_orthogonal_equal_norm():
    gen = torch.Generator().manual_seed(0)
    j = torch.randn(3, 10, generator=gen, dtype=torch.float64) * torch.tensor(
        [[0.1], [1.0], [5.0]], dtype=torch.float64
    )
    g = j @ j.T
    b = align_gram(g, torch.finfo(torch.float32).eps)
    lam_min = torch.linalg.eigvalsh(g).min()
    torch.testing.assert_close(b @ g @ b, lam_min * torch.eye(3, dtype=torch.float64))
    w = _aligned(3).weigh(j.float(), torch.ones(3))
    torch.testing.assert_close(w.double(), (b @ torch.ones(3, dtype=torch.float64)), rtol=1e-4, atol=1e-5)


def test_value_no_conflict_is_ew():
    torch.testing.assert_close(_aligned(3).weigh(torch.eye(3, 6) * 4.0, torch.ones(3)), torch.ones(3))
    same = torch.tensor([[1.0, 2.0, -1.0]]).repeat(2, 1)
    torch.testing.assert_close(_aligned(2).weigh(same, torch.ones(2)), torch.ones(2), rtol=1e-4, atol=1e-4)


def test_wart_degenerate_gradients_stay_finite():
    torch.testing.assert_close(_aligned(2).weigh(torch.zeros(2, 3), torch.ones(2)), torch.ones(2))
    j = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])  # rank 2 < T
    assert torch.isfinite(_aligned(3).weigh(j, torch.ones(3))).all()
