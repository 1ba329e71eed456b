"""CAGrad on fixed gradient matrices: the update maximises the worst task's improvement in the ball."""

import math

import numpy as np
import pytest
import torch

from mtlpose.weighting.cagrad import CAGrad, cagrad_weights


def test_value_best_worst_case_in_ball():
    j = np.array([[1.0, 0.2], [-0.6, 1.0], [0.1, -0.3]])
    c = 0.5
    w = cagrad_weights(j @ j.T, c)
    d = w @ j
    g0 = j.mean(0)
    radius = c * np.linalg.norm(g0)
    assert np.linalg.norm(d - g0) == pytest.approx(radius, rel=1e-3)
    # Brute force over the ball's boundary (the worst-case objective is concave: optimum on it).
    angles = np.linspace(0, 2 * math.pi, 20000)
    cand = g0 + radius * np.stack([np.cos(angles), np.sin(angles)], 1)
    best = (cand @ j.T).min(1).max()
    assert (j @ d).min() == pytest.approx(best, abs=1e-4)
    assert (j @ d).min() > (j @ g0).min()


def test_value_scale_and_rescale():
    j = torch.tensor([[1.0, 0.0], [-0.5, 1.0]])
    raw = cagrad_weights((j @ j.T).double().numpy(), 0.4)
    for rescale, div in ((0, 1.0), (1, 1.16), (2, 1.4)):
        s = CAGrad(c=0.4, rescale=rescale)
        s.setup(["P", "H"])
        torch.testing.assert_close(s.weigh(j, torch.ones(2)), torch.from_numpy(2 * raw / div).float())


def test_value_identical_gradients_are_ew():
    s = CAGrad(c=0.5, rescale=2)
    s.setup(["P", "H", "B"])
    same = torch.tensor([[0.3, -1.0, 2.0]]).repeat(3, 1)
    torch.testing.assert_close(s.weigh(same, torch.ones(3)), torch.ones(3), rtol=1e-4, atol=1e-4)
    s = CAGrad(c=0.0, rescale=0)
    s.setup(["P", "H"])
    torch.testing.assert_close(s.weigh(torch.tensor([[1.0, 0.0], [-0.9, 0.2]]), torch.ones(2)), torch.ones(2))
