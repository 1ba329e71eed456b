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

from mtlpose.geometry import Camera
from mtlpose.render.look import Realism
from mtlpose.render.scene import EARTH_RADIUS_KM, Lighting

MODES = ("random", "trajectory")


@dataclass(frozen=True)
class PoseConfig:
    """How poses and light are drawn.

    Attributes:
        mode: ``random`` or ``trajectory``.
        range_m: (min, max) distance camera to target centre, metres (random mode).
        center_margin: the target centre projects inside ``[m, 1 - m]`` of the frame (fraction).
        attitude_spread_deg: random mode: the largest angle between an image's attitude and
            ``attitude_nominal`` (180: all of SO(3)); draws are uniform (Haar) inside that ball.
        attitude_nominal: (w, x, y, z) centre of the attitude ball.
        sequence_length: frames per trajectory.
        start_range_m, end_range_m: distance at the first and last frame of a trajectory, metres.
        tumble_deg_per_frame: (min, max) target body rate, degrees per frame.
        orbit_deg: (min, max) fly-around angle over a whole trajectory, degrees.
        sun_max_phase_deg: largest angle between the sun and the camera seen from the target
            (0: lit from behind the camera; above 90 the visible side can be in shadow).
        irradiance: (min, max) sun irradiance, uniform.
        earth_probability: share of images with the Earth in view (only used when it is drawn).
        altitude_km: orbit altitude, sets the Earth's angular radius.
        exposure_stops: exposure jitter, a factor 2**U(-s, s) on the linear image (0: off).
        noise_std: (min, max) std of additive Gaussian sensor noise on [0, 1] pixel values, drawn
            per image ((0, 0): off).
    """

    mode: str = "random"
    range_m: tuple[float, float] = (1.0, 25.0)
    center_margin: float = 0.1
    attitude_spread_deg: float = 180.0
    attitude_nominal: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    sequence_length: int = 100
    start_range_m: float = 25.0
    end_range_m: float = 2.0
    tumble_deg_per_frame: tuple[float, float] = (0.0, 2.0)
    orbit_deg: tuple[float, float] = (0.0, 90.0)
    sun_max_phase_deg: float = 110.0
    irradiance: tuple[float, float] = (5.0, 12.0)
    earth_probability: float = 0.5
    altitude_km: float = 500.0
    exposure_stops: float = 0.0
    noise_std: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; choose one of {', '.join(MODES)}")
        lo, hi = self.range_m
        if not 0 < lo <= hi:
            raise ValueError(f"range_m must satisfy 0 < min <= max, got min={lo} max={hi}")
        if self.end_range_m <= 0 or self.start_range_m <= 0:
            raise ValueError("start_range_m and end_range_m must be positive")
        if not 0 <= self.center_margin < 0.5:
            raise ValueError(f"center_margin must lie in [0, 0.5), got {self.center_margin}")
        if not 0 < self.attitude_spread_deg <= 180:
            raise ValueError(f"attitude_spread_deg must lie in (0, 180], got {self.attitude_spread_deg}")
        if len(self.attitude_nominal) != 4 or not np.isclose(
            np.linalg.norm(self.attitude_nominal), 1, atol=1e-3
        ):
            raise ValueError(
                f"attitude_nominal must be a unit quaternion (w, x, y, z), got {self.attitude_nominal}"
            )
        if self.sequence_length < 1:
            raise ValueError(f"sequence_length must be >= 1, got {self.sequence_length}")
        if not 0 <= self.irradiance[0] <= self.irradiance[1]:
            raise ValueError(f"irradiance must satisfy 0 <= min <= max, got {self.irradiance}")
        if not 0 <= self.noise_std[0] <= self.noise_std[1]:
            raise ValueError(f"noise_std must satisfy 0 <= min <= max, got {self.noise_std}")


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


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """Uniform on SO(3): a normalised 4D Gaussian, sign fixed to w >= 0."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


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
    nominal = np.asarray(nominal, float) / np.linalg.norm(nominal)
    q = quat_mul(nominal, axis_angle_quat(_unit(rng), angle))
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) Hamilton rotation matrix of a unit (w, x, y, z) quaternion.

    The same matrix as ``mtlpose.geometry.quaternion_to_rotation_matrix`` (tested), in numpy: it runs
    once or twice per image, where a torch call would cost more than the rest of the pose sampling.
    """
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of (w, x, y, z) quaternions (rotation b first, then a)."""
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


def axis_angle_quat(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle_rad / 2)], math.sin(angle_rad / 2) * axis])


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
        cfg: pose and light settings.
        camera: the camera (the frame the target centre must project into).
        centre_body: (3,) the target point placed in the frame, body frame, metres.
        earth: whether the scene draws the Earth.
        realism: the realistic look's settings, or None for the simple look. With them every image
            also gets an Earth direction out of view (when the Earth is not in view), no image puts
            the target in the Earth's shadow, and the Earth's reflected light is set; these draws
            come from a stream of their own, so poses are those of the simple look.
    """

    def __init__(
        self,
        cfg: PoseConfig,
        camera: Camera,
        centre_body: np.ndarray,
        earth: bool = False,
        realism: Realism | None = None,
    ) -> None:
        self.cfg, self.camera, self.earth, self.realism = cfg, camera, earth, realism
        self.centre = np.asarray(centre_body, float)
        self.Kinv = np.linalg.inv(camera.K)

    def _ray(self, u: float, v: float) -> np.ndarray:
        d = self.Kinv @ np.array([u, v, 1.0])
        return d / np.linalg.norm(d)

    def _place(self, q: np.ndarray, centre_dir: np.ndarray, range_m: float) -> tuple[np.ndarray, np.ndarray]:
        R = quat_to_matrix(q)
        return R, range_m * centre_dir - R @ self.centre

    def _light(self, rng: np.random.Generator) -> Lighting:
        cfg = self.cfg
        to_sun = _cone(np.array([0.0, 0.0, -1.0]), math.radians(cfg.sun_max_phase_deg), rng)
        irr = rng.uniform(*cfg.irradiance)
        earth_dir = spin = None
        if self.earth and rng.uniform() < cfg.earth_probability:
            earth_dir = self._earth_in_view(rng)
            spin = quat_to_matrix(random_quaternion(rng))
        return Lighting(-to_sun, irr, earth_dir, spin)

    def _earth_in_view(self, rng: np.random.Generator) -> np.ndarray:
        rho = math.asin(EARTH_RADIUS_KM / (EARTH_RADIUS_KM + self.cfg.altitude_km))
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
        rho = math.asin(EARTH_RADIUS_KM / (EARTH_RADIUS_KM + self.cfg.altitude_km))
        to_sun = -np.asarray(light.direction_cam, float)
        clear = math.cos(rho + math.radians(3.0))  # the sun stays 3 deg outside the Earth's disc
        e, in_view = light.earth_dir_cam, light.earth_dir_cam is not None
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
        spin = light.earth_spin if light.earth_spin is not None else quat_to_matrix(random_quaternion(rng))
        shine = 0.0
        if self.realism.earthshine:
            lit = (1.0 - float(e @ to_sun)) / 2.0  # share of the Earth's visible disc in daylight
            shine = light.irradiance * self.realism.earth_albedo * math.sin(rho) ** 2 * lit
        return Lighting(light.direction_cam, light.irradiance, e, spin, in_view, shine)

    def _finish(self, rng, q, R, t, light, sequence, frame) -> Shot:
        cfg = self.cfg
        return Shot(
            q=q,
            t=t,
            R=R,
            light=light,
            seed=int(rng.integers(0, 2**31 - 1)),
            exposure=float(2.0 ** rng.uniform(-cfg.exposure_stops, cfg.exposure_stops)),
            noise_std=float(rng.uniform(*cfg.noise_std)),
            sequence=sequence,
            frame=frame,
        )

    def shot(self, seed: int, index: int) -> Shot:
        """The shot of image ``index``; the same ``(seed, index)`` always gives the same shot."""
        if self.cfg.mode == "random":
            return self._random(seed, index)
        return self._trajectory(seed, index)

    def _random(self, seed: int, index: int) -> Shot:
        cfg, W, H = self.cfg, self.camera.width, self.camera.height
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
        cfg, W, H = self.cfg, self.camera.width, self.camera.height
        L = cfg.sequence_length
        seq, k = divmod(index, L)
        srng = np.random.default_rng([seed, seq, 1])
        q0 = random_quaternion(srng)
        spin_axis = _unit(srng)
        rate = math.radians(srng.uniform(*cfg.tumble_deg_per_frame))
        orbit_axis = _perpendicular(np.array([0.0, 0.0, 1.0]), srng)
        orbit = math.radians(srng.uniform(*cfg.orbit_deg))
        m = cfg.center_margin
        amp = np.array([W, H]) * srng.uniform(0, 0.5 - m, 2) * 0.5
        ph = srng.uniform(0, 2 * math.pi, 2)
        light = self._light(srng)
        if self.realism is not None:
            light = self._realistic_light(light, [seed, seq, 1])
        tau = k / (L - 1) if L > 1 else 0.0
        range_m = cfg.start_range_m * (cfg.end_range_m / cfg.start_range_m) ** tau
        uv = np.array([W, H]) / 2 + amp * np.sin(2 * math.pi * tau + ph)
        # Flying around the target by phi looks, from the chaser, like the target turning by -phi.
        q = quat_mul(
            axis_angle_quat(orbit_axis, -orbit * tau), quat_mul(q0, axis_angle_quat(spin_axis, rate * k))
        )
        q = q / np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        R, t = self._place(q, self._ray(*uv), range_m)
        rng = np.random.default_rng([seed, index])
        return self._finish(rng, q, R, t, light, seq, k)
