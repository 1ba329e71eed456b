import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mtlpose.geometry import Camera, project_body_points
from mtlpose.render.config import (
    BackgroundConf,
    PosesConf,
    RenderConfig,
    RenderConfigError,
    SunConf,
    TrajectoryConf,
)
from mtlpose.render.poses import PoseSampler, quaternion_near, random_quaternion

CAM = Camera(512, 512, 35.0)
CENTRE = np.array([0.0, -0.04, 0.16])


def _settings(**kw) -> RenderConfig:
    return RenderConfig(out_dir="unused", num_images=1, **kw)


# The hand-written quaternion helpers the sampler used before scipy's Rotation, kept as the reference.
def _ref_matrix(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _ref_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _ref_axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def _ref_random_quaternion(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _fixed_quaternions(n=20):
    q = np.random.default_rng(11).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_rotation_matrix_is_the_hand_written_one():
    """scipy's matrix of a (w, x, y, z) quaternion, as the sampler takes it, is the Hamilton matrix of
    the former helper (and so that of mtlpose.geometry, tested below)."""
    for q in _fixed_quaternions():
        np.testing.assert_allclose(
            Rotation.from_quat(q, scalar_first=True).as_matrix(), _ref_matrix(q), atol=1e-14
        )


def test_composition_is_the_hamilton_product():
    """``Rotation(a) * Rotation(b)`` (b first, then a) is the former ``quat_mul(a, b)``, up to the sign."""
    qs = _fixed_quaternions()
    for a, b in zip(qs[::2], qs[1::2], strict=True):
        got = (Rotation.from_quat(a, scalar_first=True) * Rotation.from_quat(b, scalar_first=True)).as_quat(
            scalar_first=True
        )
        want = _ref_mul(a, b)
        np.testing.assert_allclose(got * np.sign(got[0] * want[0]), want, atol=1e-14)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, -1.2, math.pi, 3.4, -5.0])
def test_rotvec_is_the_axis_angle_quaternion(angle):
    """``from_rotvec(unit axis * angle)`` is the former ``axis_angle_quat(axis, angle)`` for every angle
    the trajectories use (negative ones and ones past pi included), sign and all."""
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    got = Rotation.from_rotvec(axis * angle).as_quat(scalar_first=True)
    want = _ref_axis_angle(axis, angle)
    np.testing.assert_allclose(got * np.sign(got[0] * want[0] or 1.0), want, atol=1e-14)


def test_random_quaternion_is_the_hand_written_one():
    """The same draws give the same quaternion as the former helper (datasets do not change)."""
    a, b = np.random.default_rng(2), np.random.default_rng(2)
    for _ in range(50):
        np.testing.assert_allclose(random_quaternion(a), _ref_random_quaternion(b), atol=1e-15)
    assert a.normal() == b.normal()  # and the streams stay in step


def test_quaternion_near_is_the_hand_written_one():
    nominal = np.array([0.9063, 0.2988, 0.2988, 0.0])
    a, b = np.random.default_rng(4), np.random.default_rng(4)
    for _ in range(50):
        got = quaternion_near(a, nominal, 60.0)
        # The former formula: q = nominal * delta about a uniform axis, normalised, sign w >= 0.
        top = math.radians(60.0)
        while True:
            angle = b.uniform(0.0, top)
            if b.uniform() * (1 - math.cos(top)) <= 1 - math.cos(angle):
                break
        axis = b.normal(size=3)
        q = _ref_mul(nominal / np.linalg.norm(nominal), _ref_axis_angle(axis / np.linalg.norm(axis), angle))
        q /= np.linalg.norm(q)
        np.testing.assert_allclose(got, q if q[0] >= 0 else -q, atol=1e-14)


# Shots drawn by the sampler before it used scipy's Rotation (seed 4, a 128 px camera, the Earth on):
# (sampler, index) -> (q, t). The same settings must keep giving them.
PINNED = {
    ("random", 0): (
        [0.34079861683160045, 0.09135351304263678, -0.8699026256857795, -0.34464512218428894],
        [1.200740202360853, -1.3133700392832364, 20.288285464580532],
    ),
    ("random", 5): (
        [0.1281485591797751, -0.10606553031981067, 0.41851835368029994, -0.8928440164389614],
        [-2.487545417224226, -0.3590473589172528, 17.24426963224299],
    ),
    ("near", 1): (
        [0.7410484060277429, 0.2443478181993649, 0.4237357543170257, 0.4599884935281891],
        [-2.7917530361140943, 1.3401890222418726, 11.31115037051137],
    ),
    ("near", 7): (
        [0.5878195935142831, 0.5271153938735983, 0.612290455018126, -0.041447384910034996],
        [0.6691206617593655, 1.5693959660819865, 12.473615989172925],
    ),
    ("trajectory", 3): (
        [0.7754898405191628, 0.01727069039250523, 0.18163520287055476, 0.6044219416790741],
        [-0.7851879692811391, 0.472704279495024, 6.8796101907803795],
    ),
    ("trajectory", 9): (
        [0.13736015727960896, -0.7297167034178482, -0.3666331000002728, 0.5605585517404043],
        [0.0878473146055861, 0.17365720645616423, 10.79956069687172],
    ),
}


def _pinned_sampler(kind: str) -> PoseSampler:
    bg = BackgroundConf(earth=True)
    if kind == "random":
        s = _settings(background=bg)
    elif kind == "near":
        s = _settings(
            background=bg,
            look="realistic",
            poses=PosesConf(attitude_spread_deg=60, attitude_nominal=[0.9063, 0.2988, 0.2988, 0.0]),
        )
    else:
        traj = PosesConf(trajectory=TrajectoryConf(sequence_length=7))
        s = _settings(background=bg, look="realistic", mode="trajectory", poses=traj)
    return PoseSampler(s, Camera(128, 128, 35.0), CENTRE)


@pytest.mark.parametrize("kind, index", list(PINNED))
def test_shots_are_those_drawn_before(kind, index):
    shot = _pinned_sampler(kind).shot(4, index)
    q, t = PINNED[kind, index]
    np.testing.assert_allclose(shot.q, q, atol=1e-12)
    np.testing.assert_allclose(shot.t, t, atol=1e-12)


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
    delta = np.stack([_ref_mul(nominal * [1, -1, -1, -1], x) for x in q])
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
    s = PoseSampler(_settings(poses=PosesConf(range_m=[1.0, 25.0], center_margin=0.1)), CAM, CENTRE)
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
    s = PoseSampler(_settings(), CAM, CENTRE)
    a, b, c = s.shot(1, 5), s.shot(1, 5), s.shot(2, 5)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.t, b.t)
    assert a.seed == b.seed and not np.allclose(a.q, c.q)


def test_trajectory_is_smooth_and_approaches():
    traj = TrajectoryConf(sequence_length=50, start_range_m=25.0, end_range_m=2.0)
    s = PoseSampler(_settings(mode="trajectory", poses=PosesConf(trajectory=traj)), CAM, CENTRE)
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


def test_rotation_matrix_matches_geometry():
    import torch

    from mtlpose.geometry import quaternion_to_rotation_matrix

    rng = np.random.default_rng(3)
    for _ in range(20):
        q = random_quaternion(rng)
        R = quaternion_to_rotation_matrix(torch.as_tensor(q)).numpy()
        np.testing.assert_allclose(Rotation.from_quat(q, scalar_first=True).as_matrix(), R, atol=1e-12)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(poses=PosesConf(range_m=[25.0, 1.0])), "range_m"),
        (dict(mode="spiral"), "unknown mode"),
        (dict(poses=PosesConf(center_margin=0.6)), "center_margin"),
        (dict(sun=SunConf(irradiance=[3.0, 1.0])), "irradiance"),
        (dict(poses=PosesConf(attitude_spread_deg=0.0)), "attitude_spread_deg"),
        (dict(poses=PosesConf(attitude_spread_deg=200.0)), "attitude_spread_deg"),
        (dict(poses=PosesConf(attitude_nominal=[1.0, 1.0, 0.0, 0.0])), "unit quaternion"),
        (dict(poses=PosesConf(trajectory=TrajectoryConf(sequence_length=0))), "sequence_length"),
        (dict(poses=PosesConf(trajectory=TrajectoryConf(end_range_m=0.0))), "end_range_m"),
        (dict(background=BackgroundConf(altitude_km=0)), "altitude_km"),
    ],
)
def test_bad_options(kw, match):
    with pytest.raises(RenderConfigError, match=match):
        _settings(**kw)
