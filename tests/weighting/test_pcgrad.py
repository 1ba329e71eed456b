"""PCGrad on fixed gradient matrices: conflicting components removed, no conflict = sum."""

import random

import torch

from mtlpose.weighting.pcgrad import PCGrad


def _pcgrad(seed=0, num_tasks=2):
    s = PCGrad(seed=seed)
    s.setup("PHBS"[:num_tasks])
    return s


def test_value_two_conflicting_gradients():
    j = torch.tensor([[1.0, 0.0], [-1.0, 1.0]])
    d = _pcgrad().weigh(j, torch.ones(2)) @ j
    # pc_1 = g1 - <g1,g2>/|g2|^2 g2 = (0.5, 0.5), pc_2 = g2 - <g2,g1>/|g1|^2 g1 = (0, 1)
    torch.testing.assert_close(d, torch.tensor([0.5, 1.5]))
    assert (j @ d >= 0).all()


def test_value_no_conflict_is_sum():
    j = torch.tensor([[1.0, 0.2, 0.0], [0.5, 1.0, 0.1], [0.0, 0.3, 2.0]])
    torch.testing.assert_close(_pcgrad(num_tasks=3).weigh(j, torch.ones(3)), torch.ones(3))


def _reference(j, gen):
    """PCGrad on the vectors themselves, with the orders drawn from ``gen``."""
    out = torch.zeros(j.shape[1], dtype=torch.float64)
    j = j.double()
    for i in range(j.shape[0]):
        pc = j[i].clone()
        for k in torch.randperm(j.shape[0], generator=gen).tolist():
            dot = pc @ j[k]
            if dot < 0:
                pc -= dot / (j[k] @ j[k]) * j[k]
        out += pc
    return out.float()


def test_value_matches_vector_surgery_and_seed():
    gen = torch.Generator().manual_seed(1)
    s, orders = _pcgrad(seed=5, num_tasks=4), torch.Generator().manual_seed(5)
    for _ in range(5):
        j = torch.randn(4, 9, generator=gen)
        torch.testing.assert_close(s.weigh(j, torch.ones(4)) @ j, _reference(j, orders), rtol=1e-5, atol=1e-5)
    # Same seed, same sequence; the global generators are not consumed.
    state, py_state = torch.random.get_rng_state(), random.getstate()
    a, b = _pcgrad(seed=2, num_tasks=4), _pcgrad(seed=2, num_tasks=4)
    j = torch.randn(4, 9, generator=gen)
    torch.testing.assert_close(a.weigh(j, torch.ones(4)), b.weigh(j, torch.ones(4)))
    assert torch.equal(torch.random.get_rng_state(), state) and random.getstate() == py_state
