"""Pose, sun and Earth placement per image, deterministic in ``(seed, index)``.

``random`` mode draws every image independently: a uniform rotation on SO(3) (or, with
``attitude_spread_deg`` below 180, uniform among the rotations within that angle of
``attitude_nominal``), a range uniform in ``range_m`` and a lateral offset that puts the target centre
at a uniform position inside the frame (minus a margin). ``trajectory`` mode cuts the index range
into sequences of ``sequence_length`` frames, ordered in time: a geometric approach from
``start_range_m`` to ``end_range_m`` while the chaser flies around the target and the target tumbles
at a constant body rate.

Convention:
    Poses are ``(q, t)`` with ``p_cam = R(q) p_body + t`` (``mtlpose.geometry``), q = (w, x, y, z)
    with w >= 0. Directions are unit vectors in the OpenCV camera frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mtlpose.geometry import Camera
from mtlpose.render.config import RenderConfig
from mtlpose.render.earth import earth_angular_radius
from mtlpose.render.scene import Lighting


@dataclass(frozen=True)
class Shot:
    """Everything that varies per image.

    Attributes:
        q: (4,) quaternion (w, x, y, z), body to camera.
        t: (3,) body origin in the camera frame, metres.
        R: (3, 3) rotation matrix of q.
        light: sun and Earth placement.
        seed: sampler seed of the render (uint32).
        exposure: factor on the linear image.
        noise_std: std of the Gaussian sensor noise on [0, 1] pixel values.
        sequence: trajectory number (random mode: the image index).
        frame: frame number inside the trajectory (random mode: 0).
    """

    q: np.ndarray
    t: np.ndarray
    R: np.ndarray
    light: Lighting
    seed: int
    exposure: float
    noise_std: float
    sequence: int
    frame: int


def _rotation(q) -> Rotation:
    return Rotation.from_quat(q, scalar_first=True)


def _quat(r: Rotation) -> np.ndarray:
    """(w, x, y, z) with w >= 0."""
    return r.as_quat(canonical=True, scalar_first=True)


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """Uniform on SO(3): a normalised 4D Gaussian read as (w, x, y, z), sign fixed to w >= 0."""
    return _quat(_rotation(rng.normal(size=4)))


def quaternion_near(rng: np.random.Generator, nominal: np.ndarray, spread_deg: float) -> np.ndarray:
    """Uniform (Haar) among the rotations within ``spread_deg`` of ``nominal``, sign w >= 0.

    The angle of a Haar-uniform rotation has density proportional to 1 - cos(angle) on [0, pi]; it is
    drawn on [0, spread] by rejection against that density, about a uniform axis, and applied after
    the nominal rotation in the body frame (q = nominal * delta).
    """
    if spread_deg >= 180.0:
        return random_quaternion(rng)
    top = math.radians(spread_deg)
    while True:
        angle = rng.uniform(0.0, top)
        if rng.uniform() * (1 - math.cos(top)) <= 1 - math.cos(angle):
            break
    return _quat(_rotation(nominal) * Rotation.from_rotvec(_unit(rng) * angle))


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _perpendicular(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    p = np.cross(v, _unit(rng))
    return p / np.linalg.norm(p)


def _cone(axis: np.ndarray, max_angle_rad: float, rng: np.random.Generator) -> np.ndarray:
    """Uniform direction within ``max_angle_rad`` of ``axis`` (uniform in solid angle)."""
    cos_t = rng.uniform(math.cos(max_angle_rad), 1.0)
    sin_t = math.sqrt(max(0.0, 1 - cos_t * cos_t))
    a = _perpendicular(axis, rng)
    b = np.cross(axis, a)
    phi = rng.uniform(0, 2 * math.pi)
    return cos_t * axis + sin_t * (math.cos(phi) * a + math.sin(phi) * b)


class PoseSampler:
    """Draws the :class:`Shot` of image ``index`` for a dataset ``seed``.

    Args:
        settings: the render settings (mode, poses, sun, sensor, the Earth; and the look: the
            realistic one also gives every image an Earth direction out of view when the Earth is
            not in view, puts no target in the Earth's shadow and sets the Earth's reflected light;
            these draws come from a stream of their own, so poses are those of the simple look).
        camera: the camera (the frame the target centre must project into).
        centre_body: (3,) the target point placed in the frame, body frame, metres.
    """

    def __init__(self, settings: RenderConfig, camera: Camera, centre_body: np.ndarray) -> None:
        self.s, self.camera = settings, camera
        self.realism = settings.realistic if settings.look == "realistic" else None
        self.rho = earth_angular_radius(settings.background.altitude_km)
        self.centre = np.asarray(centre_body, float)
        self.Kinv = np.linalg.inv(camera.K)

    def _ray(self, u: float, v: float) -> np.ndarray:
        d = self.Kinv @ np.array([u, v, 1.0])
        return d / np.linalg.norm(d)

    def _place(self, q: np.ndarray, centre_dir: np.ndarray, range_m: float) -> tuple[np.ndarray, np.ndarray]:
        R = _rotation(q).as_matrix()
        return R, range_m * centre_dir - R @ self.centre

    def _light(self, rng: np.random.Generator) -> Lighting:
        sun, bg = self.s.sun, self.s.background
        to_sun = _cone(np.array([0.0, 0.0, -1.0]), math.radians(sun.max_phase_deg), rng)
        irr = rng.uniform(*sun.irradiance)
        if bg.earth and rng.uniform() < bg.earth_probability:
            earth_dir = self._earth_in_view(rng)
            return Lighting(-to_sun, irr, earth_dir, _rotation(rng.normal(size=4)).as_matrix(), True)
        return Lighting(-to_sun, irr)

    def _earth_in_view(self, rng: np.random.Generator) -> np.ndarray:
        rho = self.rho
        half = math.radians(self.camera.fov_deg) / 2
        # Angle from the optical axis to the Earth's centre: from the axis inside the disc to
        # the limb just crossing the frame.
        theta = rng.uniform(max(0.0, rho - half), rho + 0.9 * half)
        phi = rng.uniform(0, 2 * math.pi)
        return np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])

    def _realistic_light(self, light: Lighting, key: list[int]) -> Lighting:
        """The Earth of the realistic look: in view or out of view, never eclipsing the sun, and its
        reflected sunlight on the target (Bond albedo x view factor sin^2(rho) x lit share)."""
        rng = np.random.default_rng([*key, 3])
        rho = self.rho
        to_sun = -np.asarray(light.direction_cam, float)
        clear = math.cos(rho + math.radians(3.0))  # the sun stays 3 deg outside the Earth's disc
        e, in_view = light.earth_dir_cam, light.earth_in_view
        for _ in range(64):
            if not in_view or float(e @ to_sun) < clear:
                break
            e = self._earth_in_view(rng)
        else:
            in_view = False
        if not in_view:
            W, H = self.camera.width, self.camera.height
            corner = math.atan(math.hypot(W / 2, H / 2) / self.camera.fx)
            # Out of view: the whole disc (and its glow) outside the frame's corner cone.
            far = math.cos(rho + corner + math.radians(2.0))
            while True:
                e = _unit(rng)
                if e[2] < far and float(e @ to_sun) < clear:
                    break
        spin = light.earth_spin if light.earth_spin is not None else _rotation(rng.normal(size=4)).as_matrix()
        shine = 0.0
        if self.realism.earthshine:
            lit = (1.0 - float(e @ to_sun)) / 2.0  # share of the Earth's visible disc in daylight
            shine = light.irradiance * self.realism.earth_albedo * math.sin(rho) ** 2 * lit
        return Lighting(light.direction_cam, light.irradiance, e, spin, in_view, shine)

    def _finish(self, rng, q, R, t, light, sequence, frame) -> Shot:
        sensor = self.s.sensor
        return Shot(
            q=q,
            t=t,
            R=R,
            light=light,
            seed=int(rng.integers(0, 2**31 - 1)),
            exposure=float(2.0 ** rng.uniform(-sensor.exposure_stops, sensor.exposure_stops)),
            noise_std=float(rng.uniform(*sensor.noise_std)),
            sequence=sequence,
            frame=frame,
        )

    def shot(self, seed: int, index: int) -> Shot:
        """The shot of image ``index``; the same ``(seed, index)`` always gives the same shot."""
        if self.s.mode == "random":
            return self._random(seed, index)
        return self._trajectory(seed, index)

    def _random(self, seed: int, index: int) -> Shot:
        cfg, W, H = self.s.poses, self.camera.width, self.camera.height
        rng = np.random.default_rng([seed, index])
        q = quaternion_near(rng, cfg.attitude_nominal, cfg.attitude_spread_deg)
        m = cfg.center_margin
        u, v = rng.uniform(m * W, (1 - m) * W), rng.uniform(m * H, (1 - m) * H)
        R, t = self._place(q, self._ray(u, v), rng.uniform(*cfg.range_m))
        light = self._light(rng)
        if self.realism is not None:
            light = self._realistic_light(light, [seed, index])
        return self._finish(rng, q, R, t, light, index, 0)

    def _trajectory(self, seed: int, index: int) -> Shot:
        cfg, W, H = self.s.poses.trajectory, self.camera.width, self.camera.height
        L = cfg.sequence_length
        seq, k = divmod(index, L)
        srng = np.random.default_rng([seed, seq, 1])
        q0 = random_quaternion(srng)
        spin_axis = _unit(srng)
        rate = math.radians(srng.uniform(*cfg.tumble_deg_per_frame))
        orbit_axis = _perpendicular(np.array([0.0, 0.0, 1.0]), srng)
        orbit = math.radians(srng.uniform(*cfg.orbit_deg))
        m = self.s.poses.center_margin
        amp = np.array([W, H]) * srng.uniform(0, 0.5 - m, 2) * 0.5
        ph = srng.uniform(0, 2 * math.pi, 2)
        light = self._light(srng)
        if self.realism is not None:
            light = self._realistic_light(light, [seed, seq, 1])
        tau = k / (L - 1) if L > 1 else 0.0
        range_m = cfg.start_range_m * (cfg.end_range_m / cfg.start_range_m) ** tau
        uv = np.array([W, H]) / 2 + amp * np.sin(2 * math.pi * tau + ph)
        # Flying around the target by phi looks, from the chaser, like the target turning by -phi.
        tumble = _rotation(q0) * Rotation.from_rotvec(spin_axis * (rate * k))
        q = _quat(Rotation.from_rotvec(orbit_axis * (-orbit * tau)) * tumble)
        R, t = self._place(q, self._ray(*uv), range_m)
        rng = np.random.default_rng([seed, index])
        return self._finish(rng, q, R, t, light, seq, k)
