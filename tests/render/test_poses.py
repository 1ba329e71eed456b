import numpy as np
import pytest

from mtlpose.geometry import Camera, project_body_points
from mtlpose.render.poses import (
    PoseConfig,
    PoseSampler,
    axis_angle_quat,
    quat_mul,
    quat_to_matrix,
    quaternion_near,
    random_quaternion,
)

CAM = Camera(512, 512, 35.0)
CENTRE = np.array([0.0, -0.04, 0.16])


def test_random_quaternion_uniform_on_so3():
    rng = np.random.default_rng(0)
    q = np.stack([random_quaternion(rng) for _ in range(4000)])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    # Haar measure: the rotation angle has density (1 - cos a) / pi, mean pi/2 + 2/pi.
    angle = 2 * np.arccos(np.clip(q[:, 0], -1, 1))
    assert abs(angle.mean() - (np.pi / 2 + 2 / np.pi)) < 0.03
    # The rotated z axis is uniform on the sphere: each coordinate has mean 0 and variance 1/3.
    w, x, y, z = q.T
    zaxis = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], 1)
    assert np.abs(zaxis.mean(0)).max() < 0.04
    np.testing.assert_allclose((zaxis**2).mean(0), 1 / 3, atol=0.03)


def test_quaternion_near_is_haar_inside_the_ball():
    """Within the spread of the nominal attitude, and distributed as Haar restricted to that ball:
    the angle to the nominal has CDF (a - sin a) / (s - sin s) on [0, s]."""
    nominal = np.array([0.9063, 0.2988, 0.2988, 0.0])
    nominal /= np.linalg.norm(nominal)
    spread = np.radians(60.0)
    rng = np.random.default_rng(3)
    q = np.stack([quaternion_near(rng, nominal, 60.0) for _ in range(4000)])
    assert (q[:, 0] >= 0).all()
    # Angle between q and the nominal: 2 arccos |<q, nominal>|.
    angle = 2 * np.arccos(np.clip(np.abs(q @ nominal), -1, 1))
    assert angle.max() <= spread + 1e-9
    ecdf = np.sort(angle)
    cdf = (ecdf - np.sin(ecdf)) / (spread - np.sin(spread))
    ks = np.abs(cdf - np.arange(1, len(ecdf) + 1) / len(ecdf)).max()
    assert ks < 1.36 / np.sqrt(len(ecdf))  # Kolmogorov-Smirnov at 5 %
    # The deviation's axis is uniform: its mean vanishes.
    delta = np.stack([quat_mul(nominal * [1, -1, -1, -1], x) for x in q])
    axes = delta[:, 1:] * np.sign(delta[:, :1]) / np.linalg.norm(delta[:, 1:], axis=1, keepdims=True)
    assert np.abs(axes.mean(0)).max() < 0.05


def test_full_spread_keeps_the_uniform_stream():
    """spread 180 draws exactly the uniform rotations (datasets rendered before the option stay)."""
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    for _ in range(20):
        np.testing.assert_array_equal(
            quaternion_near(a, np.array([1.0, 0, 0, 0]), 180.0), random_quaternion(b)
        )


def test_random_mode_range_and_centre_in_frame():
    cfg = PoseConfig(range_m=(1.0, 25.0), center_margin=0.1)
    s = PoseSampler(cfg, CAM, CENTRE)
    ranges, uvs = [], []
    for i in range(300):
        shot = s.shot(7, i)
        c_cam = shot.R @ CENTRE + shot.t
        ranges.append(np.linalg.norm(c_cam))
        uvs.append(project_body_points(CENTRE[None], shot.q, shot.t, CAM.K).numpy()[0])
    ranges, uvs = np.array(ranges), np.array(uvs)
    assert ranges.min() >= 1.0 and ranges.max() <= 25.0
    assert ranges.min() < 3 and ranges.max() > 22  # spans the interval
    assert uvs.min() >= 0.1 * 512 - 1e-6 and uvs.max() <= 0.9 * 512 + 1e-6


def test_same_seed_and_index_same_shot():
    s = PoseSampler(PoseConfig(), CAM, CENTRE)
    a, b, c = s.shot(1, 5), s.shot(1, 5), s.shot(2, 5)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.t, b.t)
    assert a.seed == b.seed and not np.allclose(a.q, c.q)


def test_trajectory_is_smooth_and_approaches():
    cfg = PoseConfig(mode="trajectory", sequence_length=50, start_range_m=25.0, end_range_m=2.0)
    s = PoseSampler(cfg, CAM, CENTRE)
    shots = [s.shot(0, i) for i in range(50)]
    rng = np.array([np.linalg.norm(x.R @ CENTRE + x.t) for x in shots])
    np.testing.assert_allclose([rng[0], rng[-1]], [25.0, 2.0], rtol=1e-6)
    assert np.all(np.diff(rng) < 0)
    # Consecutive frames differ by small rotations (tumble <= 2 deg + orbit <= 90/49 deg per frame).
    dots = [abs(np.dot(a.q, b.q)) for a, b in zip(shots, shots[1:], strict=False)]
    step = 2 * np.degrees(np.arccos(np.minimum(1.0, dots)))
    assert max(step) < 4.0
    assert [x.frame for x in shots] == list(range(50)) and {x.sequence for x in shots} == {0}
    assert s.shot(0, 50).sequence == 1 and s.shot(0, 50).frame == 0


def test_quat_to_matrix_matches_geometry():
    import torch

    from mtlpose.geometry import quaternion_to_rotation_matrix

    rng = np.random.default_rng(3)
    for _ in range(20):
        q = random_quaternion(rng)
        R = quaternion_to_rotation_matrix(torch.as_tensor(q)).numpy()
        np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-12)


def test_quat_mul_composes_rotations():
    qa = axis_angle_quat([0, 0, 1], np.pi / 2)
    qb = axis_angle_quat([1, 0, 0], np.pi / 2)
    import torch

    from mtlpose.geometry import quaternion_to_rotation_matrix as q2r

    Ra, Rb = (q2r(torch.as_tensor(q)).numpy() for q in (qa, qb))
    np.testing.assert_allclose(q2r(torch.as_tensor(quat_mul(qa, qb))).numpy(), Ra @ Rb, atol=1e-12)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(range_m=(25.0, 1.0)), "range_m"),
        (dict(mode="spiral"), "unknown mode"),
        (dict(center_margin=0.6), "center_margin"),
        (dict(irradiance=(3.0, 1.0)), "irradiance"),
        (dict(attitude_spread_deg=0.0), "attitude_spread_deg"),
        (dict(attitude_spread_deg=200.0), "attitude_spread_deg"),
        (dict(attitude_nominal=(1.0, 1.0, 0.0, 0.0)), "unit quaternion"),
    ],
)
def test_bad_options(kw, match):
    with pytest.raises(ValueError, match=match):
        PoseConfig(**kw)
