"""The one schema of the ``mtlpose-render`` settings (``conf/render.yaml`` and its presets), checked once.

:func:`settings_from_config` merges a composed config into :class:`RenderConfig`: OmegaConf rejects
unknown keys and values of the wrong type, and the instance checks every value on construction
(:meth:`RenderConfig.__post_init__`, the only place that does), whether it comes from a config or is
built in Python. The renderer reads that object as it is. The defaults are the values of
``render.yaml`` without a preset (tested), so a test or a benchmark can name only what differs.

Numbers that may be fractional are typed ``int | float``: an integer stays an integer, so the
settings file of a dataset records each value as the config wrote it (``60``, not ``60.0``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, MissingMandatoryValue, OmegaConfBaseException

from mtlpose.data.format import SPLITS
from mtlpose.geometry import Camera

Number = int | float

MODES = ("random", "trajectory")
METHODS = ("auto", "window", "full")
LOOKS = ("simple", "realistic")
MODEL_KINDS = ("tango", "cad")


# Options whose name in the settings file differs from the config's (see RenderConfig.fingerprint).
_SETTINGS_FILE_NAMES = {"max_phase_deg": "sun_max_phase_deg"}


class RenderConfigError(ValueError):
    """Render settings that cannot work; the message names the option."""


def _list(*values: Number) -> Any:
    return field(default_factory=lambda: list(values))


@dataclass
class ResolutionConf:
    """An integer (square) or [W, H] each; ``(W, H)`` once checked. Labels refer to ``write``; a
    smaller ``write`` than ``render`` is an area filter."""

    render: Any = 1024
    write: Any = 512


@dataclass
class CameraConf:
    """The field of view (horizontal); an optional lens spec must agree with it."""

    fov_deg: Number = 35.0
    focal_mm: Number | None = None
    pixel_pitch_um: Number | None = None


@dataclass
class BackgroundConf:
    """What lies behind the target (all off: black space)."""

    earth: bool = False
    """The Earth (analytic, :mod:`mtlpose.render.earth`), in view in some images."""
    earth_probability: Number = 0.5
    """Share of the images with the Earth in view."""
    altitude_km: Number = 500
    """Orbit altitude: the Earth's angular size (:func:`mtlpose.render.earth.earth_angular_radius`)."""
    stars: bool = False
    """A star field (simple look only) of ``star_count`` stars, the brightest at ``star_brightness``."""
    star_count: int = 3000
    star_brightness: Number = 1.0


@dataclass
class TrajectoryConf:
    """Trajectory mode: sequences of ``sequence_length`` frames approaching from ``start_range_m`` to
    ``end_range_m`` while the target tumbles and the chaser flies around it ((min, max) ranges)."""

    sequence_length: int = 100
    start_range_m: Number = 25.0
    end_range_m: Number = 2.0
    tumble_deg_per_frame: list[Number] = _list(0.0, 2.0)
    orbit_deg: list[Number] = _list(0.0, 90.0)


@dataclass
class PosesConf:
    """Random mode: a range uniform in ``range_m``, the target centre inside ``[m, 1 - m]`` of the
    frame, attitudes Haar-uniform within ``attitude_spread_deg`` of ``attitude_nominal`` (w, x, y, z)."""

    range_m: list[Number] = _list(1.0, 25.0)
    center_margin: Number = 0.1
    attitude_spread_deg: Number = 180
    attitude_nominal: list[Number] = _list(1.0, 0.0, 0.0, 0.0)
    trajectory: TrajectoryConf = field(default_factory=TrajectoryConf)


@dataclass
class SunConf:
    """The largest sun-target-camera angle (0: lit from behind the camera) and the irradiance range."""

    max_phase_deg: Number = 110
    irradiance: list[Number] = _list(5.0, 12.0)


@dataclass
class SensorConf:
    """Exposure jitter 2**U(-s, s) and the (min, max) Gaussian read noise std on [0, 1] values."""

    exposure_stops: Number = 0.0
    noise_std: list[Number] = _list(0.0, 0.0)


@dataclass
class RealisticConf:
    """Settings of ``look: realistic`` (see :mod:`mtlpose.render.look`; ignored by the simple look).

    Attributes:
        detail: the detailed Tango (wrinkled MLI, cell-grid panel, antenna mounts); False keeps the
            flat boxes under the realistic camera.
        texture_seed: seed of the MLI wrinkles and panel cells.
        exposure: camera gain on the linear radiance, before the exposure jitter.
        earthshine: the Earth's reflected sunlight as a second, directional light.
        earth_albedo: Bond albedo of the Earth (its light on the target).
        full_well_e: electrons at full scale (shot noise; 0: none).
        defocus_px: (min, max) Gaussian blur sigma in written pixels, uniform per image.
        bloom: spread light above full scale into a halo of ``bloom_sigma_px`` (written pixels),
            ``bloom_strength`` the share of the excess light that goes into it.
    """

    detail: bool = True
    texture_seed: int = 0
    exposure: Number = 0.14
    earthshine: bool = True
    earth_albedo: Number = 0.3
    full_well_e: Number = 4000
    defocus_px: list[Number] = _list(0.3, 0.7)
    bloom: bool = True
    bloom_sigma_px: Number = 3.0
    bloom_strength: Number = 0.3


@dataclass
class ModelConf:
    """``tango`` (procedural) or ``cad``: ``parts`` [{file, material}, ...], a keypoints file and the
    scale of the file's units to metres."""

    kind: str = "tango"
    parts: list[dict[str, Any]] = field(default_factory=list)
    keypoints: str | None = None
    scale: Number = 1.0


@dataclass
class SplitsConf:
    """Fractions of the images per split (:data:`mtlpose.data.format.SPLITS`), summing to 1."""

    train: Number = 0.7
    validation: Number = 0.2
    test: Number = 0.1


@dataclass(kw_only=True)
class RenderConfig:
    """All options of a dataset render (``repo``, ``name`` and ``merge_only`` are read by the config
    and the app). Image ``i`` depends only on ``(seed, i)`` and the options the settings file records
    (:meth:`fingerprint`).

    Attributes:
        method: ``window`` renders only the target's window, ``full`` the whole frame, ``auto`` the
            window where the background allows it.
        variant: Mitsuba variant (``auto``, ``llvm_ad_rgb``, ``cuda_ad_rgb``, ``scalar_rgb``).
        shard, num_shards: this process renders the indices ``i % num_shards == shard``.
        merge: write the split files and the contact sheet once every image exists.
        contact_sheet: images on the contact sheet (0: none).
        progress: a progress bar (on a terminal only).
    """

    repo: str | None = None
    name: str | None = None
    out_dir: Path
    num_images: int
    seed: int = 0
    mode: str = "random"
    resolution: ResolutionConf = field(default_factory=ResolutionConf)
    camera: CameraConf = field(default_factory=CameraConf)
    spp: int = 16
    max_depth: int = 4
    variant: str = "auto"
    method: str = "auto"
    look: str = "simple"
    background: BackgroundConf = field(default_factory=BackgroundConf)
    poses: PosesConf = field(default_factory=PosesConf)
    sun: SunConf = field(default_factory=SunConf)
    sensor: SensorConf = field(default_factory=SensorConf)
    realistic: RealisticConf = field(default_factory=RealisticConf)
    model: ModelConf = field(default_factory=ModelConf)
    splits: SplitsConf = field(default_factory=SplitsConf)
    shard: int = 0
    num_shards: int = 1
    merge: bool = True
    merge_only: bool = False
    png_compression: int = 1
    contact_sheet: int = 16
    progress: bool = True

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)
        self.resolution.render = _resolution("resolution.render", self.resolution.render)
        self.resolution.write = _resolution("resolution.write", self.resolution.write)
        _check_run(self)
        _check_poses(self)
        _check_light(self)
        _check_realistic(self.realistic)

    def fingerprint(self) -> dict:
        """The settings that determine the dataset's content (a resumed render must match them), in
        the layout of the settings file. The layout predates this schema (the sun, the sensor and
        two Earth options sit under ``poses``) and stays, so that datasets rendered before resume."""
        bg = self.background
        poses = {"mode": self.mode, **asdict(self.poses)}
        poses.update(poses.pop("trajectory"))
        poses.update({_SETTINGS_FILE_NAMES.get(k, k): v for k, v in asdict(self.sun).items()})
        poses.update(
            earth_probability=bg.earth_probability, altitude_km=bg.altitude_km, **asdict(self.sensor)
        )
        d = {
            "num_images": self.num_images,
            "seed": self.seed,
            "render_resolution": self.resolution.render,
            "write_resolution": self.resolution.write,
            "fov_deg": float(self.camera.fov_deg),
            "spp": self.spp,
            "max_depth": self.max_depth,
            "method": self.method,
            "poses": poses,
            "background": asdict(bg),
            "model": asdict(self.model),
            "splits": asdict(self.splits),
            "png_compression": self.png_compression,
        }
        if self.look != "simple":
            # The simple look's settings file stays what it was before the looks existed.
            d.update(look=self.look, realism=asdict(self.realistic))
        return json.loads(json.dumps(d))


def _resolution(key: str, x) -> tuple[int, int]:
    wh = (x, x) if not isinstance(x, list | tuple) else tuple(x)
    if len(wh) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in wh):
        raise RenderConfigError(f"{key} must be an integer or [W, H] of integers, got {x!r}")
    return wh


def _length(key: str, values, n: int) -> None:
    if len(values) != n:
        raise RenderConfigError(f"{key} must have {n} values, got {list(values)}")


def _ordered(key: str, values, low: float = 0.0) -> None:
    """A (min, max) pair with ``low <= min <= max``."""
    _length(key, values, 2)
    if not low <= values[0] <= values[1]:
        raise RenderConfigError(f"{key} must satisfy {low:g} <= min <= max, got {tuple(values)}")


def _check_run(c: RenderConfig) -> None:
    if c.num_images < 1:
        raise RenderConfigError(f"num_images must be >= 1, got {c.num_images}")
    if not isinstance(c.spp, int) or c.spp <= 0:
        raise RenderConfigError(f"spp must be a positive integer, got {c.spp}")
    if c.max_depth < 1:
        raise RenderConfigError(f"max_depth must be >= 1, got {c.max_depth}")
    (rw, rh), (ww, wh) = c.resolution.render, c.resolution.write
    if min(rw, rh, ww, wh) <= 0:
        raise RenderConfigError(f"resolutions must be positive, got render {rw}x{rh}, write {ww}x{wh}")
    if ww > rw or wh > rh or ww * rh != wh * rw:
        raise RenderConfigError(
            f"write resolution {ww}x{wh} must not exceed render resolution {rw}x{rh} "
            "and must keep its aspect ratio"
        )
    cam = c.camera
    if (cam.focal_mm is None) != (cam.pixel_pitch_um is None):
        raise RenderConfigError("camera.focal_mm and camera.pixel_pitch_um must be given together")
    if cam.focal_mm is not None:
        try:  # the system is defined by FOV + resolution; a lens spec must agree with it
            Camera.check_focal(float(cam.fov_deg), rw, cam.focal_mm, cam.pixel_pitch_um)
        except ValueError as e:
            raise RenderConfigError(str(e)) from None
    for key, value, choices in (("method", c.method, METHODS), ("look", c.look, LOOKS)):
        if value not in choices:
            raise RenderConfigError(f"unknown {key} {value!r}; choose one of {', '.join(choices)}")
    fracs = asdict(c.splits)
    if set(fracs) != set(SPLITS) or any(v < 0 for v in fracs.values()):
        raise RenderConfigError(
            f"splits must give non-negative fractions for {', '.join(SPLITS)}, got {fracs}"
        )
    if abs(sum(fracs.values()) - 1.0) > 1e-6:
        raise RenderConfigError(f"split fractions must sum to 1, got {sum(fracs.values())}")
    if not 0 <= c.shard < c.num_shards:
        raise RenderConfigError(
            f"need 0 <= shard < num_shards, got shard={c.shard} num_shards={c.num_shards}"
        )
    if not 0 <= c.png_compression <= 9:
        raise RenderConfigError(f"png_compression must lie in 0..9, got {c.png_compression}")
    if c.model.kind not in MODEL_KINDS:
        raise RenderConfigError(f"unknown model.kind {c.model.kind!r}; choose tango or cad")


def _check_poses(c: RenderConfig) -> None:
    p, traj = c.poses, c.poses.trajectory
    if c.mode not in MODES:
        raise RenderConfigError(f"unknown mode {c.mode!r}; choose one of {', '.join(MODES)}")
    _length("poses.range_m", p.range_m, 2)
    lo, hi = p.range_m
    if not 0 < lo <= hi:
        raise RenderConfigError(f"range_m must satisfy 0 < min <= max, got min={lo} max={hi}")
    if not 0 <= p.center_margin < 0.5:
        raise RenderConfigError(f"center_margin must lie in [0, 0.5), got {p.center_margin}")
    if not 0 < p.attitude_spread_deg <= 180:
        raise RenderConfigError(f"attitude_spread_deg must lie in (0, 180], got {p.attitude_spread_deg}")
    _length("poses.attitude_nominal", p.attitude_nominal, 4)
    if not np.isclose(np.linalg.norm(p.attitude_nominal), 1, atol=1e-3):
        raise RenderConfigError(
            f"attitude_nominal must be a unit quaternion (w, x, y, z), got {tuple(p.attitude_nominal)}"
        )
    if traj.end_range_m <= 0 or traj.start_range_m <= 0:
        raise RenderConfigError("start_range_m and end_range_m must be positive")
    if traj.sequence_length < 1:
        raise RenderConfigError(f"sequence_length must be >= 1, got {traj.sequence_length}")
    _length("poses.trajectory.tumble_deg_per_frame", traj.tumble_deg_per_frame, 2)
    _length("poses.trajectory.orbit_deg", traj.orbit_deg, 2)


def _check_light(c: RenderConfig) -> None:
    _ordered("sun.irradiance", c.sun.irradiance)
    _ordered("sensor.noise_std", c.sensor.noise_std)
    if c.background.altitude_km <= 0:
        raise RenderConfigError(f"background.altitude_km must be > 0, got {c.background.altitude_km}")
    if c.look == "realistic" and c.background.stars:
        raise RenderConfigError(
            "background.stars cannot be used with look=realistic: at an exposure that keeps a "
            "sunlit target below full scale the brightest star reaches ~2e-3 of the target's "
            "level (1-2 steps of 8 bits, inside the read noise); use look=simple for a star field"
        )
    if c.method == "window" and c.background.stars:
        raise RenderConfigError("method=window needs a black background (stars off)")


def _check_realistic(r: RealisticConf) -> None:
    if not r.exposure > 0:
        raise RenderConfigError(f"realistic.exposure must be > 0, got {r.exposure}")
    if not 0 <= r.earth_albedo <= 1:
        raise RenderConfigError(f"realistic.earth_albedo must lie in [0, 1], got {r.earth_albedo}")
    if r.full_well_e < 0:
        raise RenderConfigError(f"realistic.full_well_e must be >= 0 (0: no shot noise), got {r.full_well_e}")
    _ordered("realistic.defocus_px", r.defocus_px)
    if r.bloom_sigma_px <= 0 or r.bloom_strength < 0:
        raise RenderConfigError("realistic.bloom_sigma_px must be > 0 and realistic.bloom_strength >= 0")


def settings_from_config(cfg: dict | DictConfig) -> RenderConfig:
    """The checked settings of a composed ``mtlpose-render`` config (a plain dict or a DictConfig).

    Raises:
        RenderConfigError: an unknown option, a value of the wrong type or one that cannot work;
            the message names the option.
    """
    try:
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(RenderConfig), cfg))
    except OmegaConfBaseException as e:
        raise RenderConfigError(_schema_error(e)) from None


def _schema_error(e: OmegaConfBaseException) -> str:
    """One line naming the option of an OmegaConf merge or conversion error."""
    key = getattr(e, "full_key", None) or ""
    msg = str(e).splitlines()[0]
    if isinstance(e, ConfigKeyError) and getattr(e, "object_type", None) is not None:
        section, _, name = key.rpartition(".")
        valid = ", ".join(f.name for f in fields(e.object_type))
        return f"unknown {section + ' ' if section else ''}option {name!r}; valid: {valid}"
    if isinstance(e, MissingMandatoryValue):
        return f"missing option {key}"
    return f"{key}: {msg}" if key else f"malformed render config: {msg}"
