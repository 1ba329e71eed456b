"""Schema of the ``mtlpose-render`` config (``conf/render.yaml`` and its presets).

OmegaConf merges a composed config into :class:`RenderConfig`, which rejects unknown keys and values
of the wrong type; :func:`mtlpose.render.dataset.settings_from_config` turns the result into the
settings the renderer uses. Options without a default (``???``) come from ``render.yaml``; the
``realistic`` block and ``look`` may be left out (the realistic look's defaults, the simple look).

Numbers that may be fractional are typed ``int | float``: an integer stays an integer, so the
settings file of a dataset records each value as the config wrote it (``60``, not ``60.0``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

from mtlpose.render.look import Realism

Number = int | float


@dataclass
class ResolutionConf:
    render: Any = MISSING  # an integer (square) or [W, H]
    write: Any = MISSING


@dataclass
class CameraConf:
    fov_deg: Number = MISSING
    focal_mm: Number | None = None
    pixel_pitch_um: Number | None = None


@dataclass
class BackgroundConf:
    earth: bool = MISSING
    earth_probability: Number = MISSING
    altitude_km: Number = MISSING
    stars: bool = MISSING
    star_count: int = MISSING
    star_brightness: Number = MISSING


@dataclass
class TrajectoryConf:
    sequence_length: int = MISSING
    start_range_m: Number = MISSING
    end_range_m: Number = MISSING
    tumble_deg_per_frame: list[Number] = MISSING
    orbit_deg: list[Number] = MISSING


@dataclass
class PosesConf:
    range_m: list[Number] = MISSING
    center_margin: Number = MISSING
    attitude_spread_deg: Number = MISSING
    attitude_nominal: list[Number] = MISSING
    trajectory: TrajectoryConf = field(default_factory=TrajectoryConf)


@dataclass
class SunConf:
    max_phase_deg: Number = MISSING
    irradiance: list[Number] = MISSING


@dataclass
class SensorConf:
    exposure_stops: Number = MISSING
    noise_std: list[Number] = MISSING


@dataclass
class RealisticConf:
    """The fields of :class:`mtlpose.render.look.Realism`, with its defaults."""

    detail: bool = Realism.detail
    texture_seed: int = Realism.texture_seed
    exposure: Number = Realism.exposure
    earthshine: bool = Realism.earthshine
    earth_albedo: Number = Realism.earth_albedo
    full_well_e: Number = Realism.full_well_e
    defocus_px: list[Number] = field(default_factory=lambda: list(Realism.defocus_px))
    bloom: bool = Realism.bloom
    bloom_sigma_px: Number = Realism.bloom_sigma_px
    bloom_strength: Number = Realism.bloom_strength


@dataclass
class ModelConf:
    kind: str = MISSING
    parts: list[dict[str, Any]] = field(default_factory=list)  # cad: [{file, material}, ...]
    keypoints: str | None = None
    scale: Number = 1.0


@dataclass
class SplitsConf:
    train: Number = MISSING
    validation: Number = MISSING
    test: Number = MISSING


@dataclass
class RenderConfig:
    """The whole ``mtlpose-render`` config (``repo``, ``name`` and ``merge_only`` are read by the
    config and the app, not by the settings)."""

    repo: str | None = None
    name: str | None = None
    out_dir: str = MISSING
    num_images: int = MISSING
    seed: int = MISSING
    mode: str = MISSING
    resolution: ResolutionConf = field(default_factory=ResolutionConf)
    camera: CameraConf = field(default_factory=CameraConf)
    spp: int = MISSING
    max_depth: int = MISSING
    variant: str = MISSING
    method: str = MISSING
    look: str = "simple"
    background: BackgroundConf = field(default_factory=BackgroundConf)
    poses: PosesConf = field(default_factory=PosesConf)
    sun: SunConf = field(default_factory=SunConf)
    sensor: SensorConf = field(default_factory=SensorConf)
    realistic: RealisticConf = field(default_factory=RealisticConf)
    model: ModelConf = field(default_factory=ModelConf)
    splits: SplitsConf = field(default_factory=SplitsConf)
    shard: int = MISSING
    num_shards: int = MISSING
    merge: bool = MISSING
    merge_only: bool = False
    png_compression: int = MISSING
    contact_sheet: int = MISSING
    progress: bool = MISSING
