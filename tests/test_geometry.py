"""Camera, pose and SPEED conventions against hand-computed truth."""

import math

import numpy as np
import pytest
import torch
from kornia.geometry.conversions import axis_angle_to_quaternion

from mtlpose.geometry import (
    Camera,
    project_body_points,
    quaternion_to_rotation_matrix,
    rotation_error,
    rotation_matrix_to_quaternion,
    speed_score,
    thresholded_speed,
)


def test_value_focal_from_fov():
    cam = Camera(1024, 1024, 35.0)
    assert cam.fx == pytest.approx(512.0 / math.tan(math.radians(17.5)))
    assert cam.fx == pytest.approx(1623.8, abs=0.1)
    assert math.degrees(2.0 * math.atan(512.0 / cam.fy)) == pytest.approx(35.0)  # square pixels


def test_convention_principal_point_is_image_centre():
    cam = Camera(1024, 1024, 35.0)
    # A point on the optical axis lands on the centre of the image, i.e. the corner shared by
    # pixels 511 and 512 (continuous convention), not on pixel centre 511.
    uv = project_body_points([[0.0, 0.0, 0.0]], [1, 0, 0, 0], [0, 0, 5.0], cam.K)
    assert uv.numpy() == pytest.approx(np.array([[512.0, 512.0]]))


def test_value_rescale_maps_pixels_by_the_factor():
    big, small = Camera(1024, 1024, 35.0), Camera(1024, 1024, 35.0).scaled(512, 512)
    assert small.fx == pytest.approx(big.fx / 2)
    pts = np.array([[0.3, -0.2, 0.1], [-0.4, 0.5, 0.2]])
    q, t = [0.9, 0.1, -0.3, 0.2], [0.2, -0.1, 7.0]
    q = np.asarray(q) / np.linalg.norm(q)
    uv_big = project_body_points(pts, q, t, big.K)
    uv_small = project_body_points(pts, q, t, small.K)
    assert uv_small.numpy() == pytest.approx(uv_big.numpy() / 2)
    with pytest.raises(ValueError, match="aspect ratio"):
        big.scaled(512, 256)


def test_value_projection_by_hand():
    cam = Camera(1024, 1024, 35.0)
    # 90 deg about z: body x -> camera y.  q = (cos45, 0, 0, sin45).
    q = [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]
    uv = project_body_points([[1.0, 0.0, 0.0]], q, [0.0, 0.0, 10.0], cam.K).numpy()[0]
    # p_cam = (0, 1, 10) -> u = cx, v = cy + f * 0.1
    assert uv == pytest.approx([512.0, 512.0 + cam.fy * 0.1])


def test_rejects_focal_that_contradicts_fov():
    Camera.check_focal(35.0, 1024, focal_mm=1623.86 * 5.86e-3, pixel_pitch_um=5.86)
    with pytest.raises(ValueError, match=r"6735\.5 px.*8\.69 deg.*1623\.9 px"):
        Camera.check_focal(35.0, 1024, focal_mm=39.47, pixel_pitch_um=5.86)


@pytest.mark.parametrize(
    "bad", [dict(width=0, height=10, fov_deg=35), dict(width=10, height=10, fov_deg=180)]
)
def test_rejects_bad_camera(bad):
    with pytest.raises(ValueError):
        Camera(**bad)


def test_value_arccos_form_equals_kelvins_quaternion_form():
    g = torch.Generator().manual_seed(0)
    q1 = torch.nn.functional.normalize(torch.randn(64, 4, generator=g, dtype=torch.float64), dim=-1)
    q2 = torch.nn.functional.normalize(torch.randn(64, 4, generator=g, dtype=torch.float64), dim=-1)
    e = rotation_error(quaternion_to_rotation_matrix(q1), quaternion_to_rotation_matrix(q2))
    kelvins = 2 * torch.arccos((q1 * q2).sum(-1).abs().clamp(max=1.0))
    assert torch.allclose(e, kelvins, atol=1e-6)
    # q and -q are the same rotation
    assert rotation_error(quaternion_to_rotation_matrix(q1), quaternion_to_rotation_matrix(-q1)).max() < 1e-6


def test_value_speed_score_parts():
    R = torch.eye(3, dtype=torch.float64)[None]
    t_true = torch.tensor([[0.0, 0.0, 10.0]], dtype=torch.float64)
    t_pred = torch.tensor([[0.3, 0.0, 10.4]], dtype=torch.float64)
    s = speed_score(R, t_pred, R, t_true)
    assert s["trans_m"].item() == pytest.approx(0.5)
    assert s["trans_rel"].item() == pytest.approx(0.05)
    assert s["speed"].item() == pytest.approx(0.05)


@pytest.mark.parametrize(
    ("rot_deg", "rel", "expected"),
    [(0.1, 1e-3, 0.0), (0.3, 1e-3, np.radians(0.3)), (0.1, 5e-3, 5e-3), (0.3, 5e-3, np.radians(0.3) + 5e-3)],
)
def test_value_thresholded_speed_is_spec2021s(rot_deg, rel, expected):
    """SPEC2021 on a HIL domain: an error under 0.169 deg / 2.173 mm per m counts as 0 (Kelvins'
    e_q = 2 acos|<q, q'>| and e_t = |r - r'| / |r| computed here from quaternions)."""
    q_true = axis_angle_to_quaternion(torch.tensor([[0.3, -0.2, 0.5]], dtype=torch.float64))
    delta = axis_angle_to_quaternion(torch.tensor([[0.0, 0.0, np.radians(rot_deg)]], dtype=torch.float64))
    R_pred = quaternion_to_rotation_matrix(delta) @ quaternion_to_rotation_matrix(q_true)
    q_pred = rotation_matrix_to_quaternion(R_pred)
    t_true = torch.tensor([[0.5, -1.0, 8.0]], dtype=torch.float64)
    t_pred = t_true + rel * t_true.norm() * torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)
    e_q = 2 * torch.arccos((q_pred * q_true).sum(-1).abs().clamp(max=1.0))
    e_t = (t_pred - t_true).norm(dim=-1) / t_true.norm(dim=-1)
    assert e_q.item() == pytest.approx(np.radians(rot_deg)) and e_t.item() == pytest.approx(rel)
    s = speed_score(
        quaternion_to_rotation_matrix(q_pred), t_pred, quaternion_to_rotation_matrix(q_true), t_true
    )
    assert thresholded_speed(s["rot_rad"], s["trans_rel"]).item() == pytest.approx(expected, abs=1e-9)
