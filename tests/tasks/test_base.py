import numpy as np
import pytest
import torch
from kornia.geometry.conversions import axis_angle_to_quaternion

from mtlpose.geometry import quaternion_to_rotation_matrix
from mtlpose.tasks.base import pose_metrics, summarize_pose


def test_value_arccos_form_equals_kelvins_quaternion_form():
    g = torch.Generator().manual_seed(0)
    q1 = axis_angle_to_quaternion(torch.randn(64, 3, generator=g, dtype=torch.float64))
    q2 = axis_angle_to_quaternion(torch.randn(64, 3, generator=g, dtype=torch.float64))
    q2[::2] = -q2[::2]  # sign ambiguity: q and -q are the same rotation
    t = torch.tensor([[0.0, 0.0, 5.0]], dtype=torch.float64).expand(64, 3)
    m = pose_metrics(
        quaternion_to_rotation_matrix(q1), t, torch.ones(64, dtype=torch.bool), {"q": q2, "t": t}
    )
    kelvins = 2 * torch.arccos((q1 * q2).sum(-1).abs().clamp(max=1.0))
    assert np.allclose(m["rot_rad"], kelvins.numpy(), atol=1e-6)
    assert np.allclose(m["speed"], m["rot_rad"])


def test_value_summary_median_iqr():
    v = np.array([1.0, 2.0, 3.0, 4.0, 100.0])
    per = {k: v for k in ("speed", "speed_thresholded", "rot_deg", "rot_rad", "trans_m", "trans_rel")}
    per["failure"] = np.array([0, 0, 1, 0, 1.0])
    s = summarize_pose(per)
    assert s["speed_median"] == 3.0 and s["speed_iqr"] == pytest.approx(2.0) and s["speed_mean"] == 22.0
    assert s["failures"] == 2.0
