import math

import numpy as np
import pytest
import torch
from scipy.optimize import brentq

from mtlpose.data.format import Record
from mtlpose.geometry import quaternion_to_rotation_matrix
from mtlpose.render.poses import quaternion_near
from mtlpose.training.prior import mean_rotation, prior_metrics

NOMINAL = np.array([0.9063, 0.2988, 0.2988, 0.0]) / np.linalg.norm([0.9063, 0.2988, 0.2988, 0.0])


def records(qs, ts):
    return [
        Record(f"img{i:06d}.png", list(map(float, q)), list(map(float, t)))
        for i, (q, t) in enumerate(zip(qs, ts, strict=True))
    ]


def ball(n, spread_deg, seed):
    rng = np.random.default_rng(seed)
    return [quaternion_near(rng, NOMINAL, spread_deg) for _ in range(n)]


def test_mean_rotation_of_a_symmetric_ball_is_its_centre():
    R = quaternion_to_rotation_matrix(torch.tensor(np.stack(ball(3000, 60.0, 0))))
    R0 = quaternion_to_rotation_matrix(torch.tensor(NOMINAL)[None])[0]
    angle = torch.arccos(((torch.trace(mean_rotation(R).T @ R0) - 1) / 2).clamp(-1, 1))
    assert math.degrees(angle) < 2.0
    assert torch.allclose(mean_rotation(R) @ mean_rotation(R).T, torch.eye(3, dtype=R.dtype), atol=1e-9)


def test_prior_of_a_constant_pose_is_exact():
    q, t = [NOMINAL] * 5, [[0.1, -0.2, 8.0]] * 5
    m = prior_metrics(records(q, t), records(q, t))
    assert m["speed_median"] < 1e-6 and m["failures"] == 0


def test_prior_rotation_error_follows_the_haar_ball():
    """Within a 60 deg ball the angle to the centre has CDF (a - sin a) / (s - sin s): median 47.6 deg."""
    s = math.radians(60.0)
    expected = math.degrees(brentq(lambda a: (a - math.sin(a)) / (s - math.sin(s)) - 0.5, 0, s))
    t = [[0.0, 0.0, 5.0]] * 3000
    m = prior_metrics(records(ball(3000, 60.0, 1), t), records(ball(3000, 60.0, 2), t))
    assert m["rot_deg_median"] == pytest.approx(expected, abs=1.5)
    assert m["trans_m_median"] < 1e-9


def test_prior_needs_both_splits():
    with pytest.raises(ValueError, match="non-empty"):
        prior_metrics([], records([NOMINAL], [[0, 0, 5.0]]))
