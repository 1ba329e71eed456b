"""Rendering a dataset: settings, sharding, resume, labels, and the merge into split files.

Layout written (``mtlpose.data.format``)::

    out_dir/
      camera.json  keypoints.json  render_settings.json
      images/img000000.png ...      masks/img000000.png ... (0/255)
      labels/img000000.json ...     one record per image, written last (marks it done)
      train.json validation.json test.json  contact_sheet.png      (by the merge)

Image ``i`` depends only on ``(seed, i)`` and the settings, so shards (``i % num_shards ==
shard``) are disjoint and can run anywhere; a rerun skips every image whose label exists; the
merge runs once all labels are there, in whichever shard finishes last (or with ``merge_only``).
"""

from __future__ import annotations

import json
import logging
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, MissingMandatoryValue, OmegaConfBaseException

from mtlpose.data.format import (
    SPLITS,
    CameraInfo,
    Record,
    atomic_write,
    write_camera,
    write_keypoints,
    write_split,
)
from mtlpose.geometry import Camera, project_body_points
from mtlpose.render.config import RenderConfig
from mtlpose.render.look import LOOKS, Realism, describe, draw_sensor, expose, exposure_stats, summarise
from mtlpose.render.poses import PoseConfig, PoseSampler, Shot
from mtlpose.render.scene import Background, Scene, lean_pool
from mtlpose.render.tango import Model, cad_model, tango_model
from mtlpose.render.writer import (
    add_noise,
    contact_sheet,
    downsample_area,
    linear_to_srgb8,
    mask_bbox,
    read_label,
    write_label,
    write_png,
)

log = logging.getLogger(__name__)

METHODS = ("auto", "window", "full")
SUMMARY_KEY = "exposure_summary"
"""Key of render_settings.json that holds the measured exposure (not part of the settings)."""


class RenderConfigError(ValueError):
    """Render settings that cannot work; the message names the option."""


@dataclass
class RenderSettings:
    """All options of a dataset render (the ``mtlpose-render`` config, as plain values).

    Attributes:
        out_dir: dataset root.
        num_images: images in the whole dataset (all shards).
        seed: dataset seed; image i depends only on (seed, i).
        render_resolution: (W, H) rendered.
        write_resolution: (W, H) written; labels refer to it. A smaller size is an area filter.
        fov_deg: horizontal field of view.
        spp: samples per pixel.
        max_depth: path tracer depth.
        variant: Mitsuba variant (``auto``, ``llvm_ad_rgb``, ``cuda_ad_rgb``, ``scalar_rgb``).
        method: ``window`` renders only the target's window (black background), ``full`` the whole
            frame, ``auto`` the window where allowed.
        poses: pose and light settings.
        background: background switches.
        model: ``{"kind": "tango"}`` or ``{"kind": "cad", "parts": [...], "keypoints": path, "scale": s}``.
        splits: fractions per split, summing to 1.
        shard, num_shards: this process renders indices ``i % num_shards == shard``.
        merge: write split files and contact sheet when the dataset is complete.
        png_compression: zlib level of the PNGs (0-9).
        contact_sheet: images on the contact sheet (0: none).
        progress: show a progress bar (on a terminal only).
        look: ``simple`` (flat-shaded boxes, images kept byte for byte) or ``realistic`` (detailed
            Tango, analytic Earth, camera model; see :mod:`mtlpose.render.look`).
        realism: settings of the realistic look.
    """

    out_dir: Path
    num_images: int
    seed: int = 0
    render_resolution: tuple[int, int] = (1024, 1024)
    write_resolution: tuple[int, int] = (512, 512)
    fov_deg: float = 35.0
    spp: int = 16
    max_depth: int = 4
    variant: str = "auto"
    method: str = "auto"
    poses: PoseConfig = field(default_factory=PoseConfig)
    background: Background = field(default_factory=Background)
    model: dict = field(default_factory=lambda: {"kind": "tango"})
    splits: dict = field(default_factory=lambda: {"train": 0.7, "validation": 0.2, "test": 0.1})
    shard: int = 0
    num_shards: int = 1
    merge: bool = True
    png_compression: int = 1
    contact_sheet: int = 16
    progress: bool = True
    look: str = "simple"
    realism: Realism = field(default_factory=Realism)

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)
        self.render_resolution = tuple(int(x) for x in self.render_resolution)
        self.write_resolution = tuple(int(x) for x in self.write_resolution)
        self.splits = dict(self.splits)
        self.model = dict(self.model)
        self.validate()

    def validate(self) -> None:
        """Raise :class:`RenderConfigError` for the first option that cannot work."""
        if self.num_images < 1:
            raise RenderConfigError(f"num_images must be >= 1, got {self.num_images}")
        if not isinstance(self.spp, int) or self.spp <= 0:
            raise RenderConfigError(f"spp must be a positive integer, got {self.spp}")
        if self.max_depth < 1:
            raise RenderConfigError(f"max_depth must be >= 1, got {self.max_depth}")
        (rw, rh), (ww, wh) = self.render_resolution, self.write_resolution
        if min(rw, rh, ww, wh) <= 0:
            raise RenderConfigError(f"resolutions must be positive, got render {rw}x{rh}, write {ww}x{wh}")
        if ww > rw or wh > rh or ww * rh != wh * rw:
            raise RenderConfigError(
                f"write resolution {ww}x{wh} must not exceed render resolution {rw}x{rh} "
                "and must keep its aspect ratio"
            )
        if self.method not in METHODS:
            raise RenderConfigError(f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")
        if self.look not in LOOKS:
            raise RenderConfigError(f"unknown look {self.look!r}; choose one of {', '.join(LOOKS)}")
        if self.look == "realistic" and self.background.stars:
            raise RenderConfigError(
                "background.stars cannot be used with look=realistic: at an exposure that keeps a "
                "sunlit target below full scale the brightest star reaches ~2e-3 of the target's "
                "level (1-2 steps of 8 bits, inside the read noise); use look=simple for a star field"
            )
        if self.method == "window" and self.look == "simple" and not self.background.black:
            raise RenderConfigError("method=window needs a black background (earth and stars off)")
        if set(self.splits) != set(SPLITS) or any(v < 0 for v in self.splits.values()):
            raise RenderConfigError(
                f"splits must give non-negative fractions for {', '.join(SPLITS)}, got {self.splits}"
            )
        if abs(sum(self.splits.values()) - 1.0) > 1e-6:
            raise RenderConfigError(f"split fractions must sum to 1, got {sum(self.splits.values())}")
        if not 0 <= self.shard < self.num_shards:
            raise RenderConfigError(
                f"need 0 <= shard < num_shards, got shard={self.shard} num_shards={self.num_shards}"
            )
        if not 0 <= self.png_compression <= 9:
            raise RenderConfigError(f"png_compression must lie in 0..9, got {self.png_compression}")
        if self.model.get("kind") not in ("tango", "cad"):
            raise RenderConfigError(f"unknown model.kind {self.model.get('kind')!r}; choose tango or cad")

    def fingerprint(self) -> dict:
        """The settings that determine the dataset's content (a resumed render must match them)."""
        d = asdict(self)
        for k in ("out_dir", "shard", "num_shards", "merge", "progress", "variant", "contact_sheet"):
            d.pop(k)
        if self.look == "simple":
            # The simple look's settings file stays what it was before the look existed.
            d.pop("look")
            d.pop("realism")
        return json.loads(json.dumps(d, default=str))


def build_model(spec: dict, detail: bool = False) -> Model:
    if spec.get("kind", "tango") == "tango":
        return tango_model(detail=detail)
    try:
        return cad_model(
            list(spec.get("parts") or []), spec.get("keypoints") or "", float(spec.get("scale", 1.0))
        )
    except ValueError as e:
        raise RenderConfigError(str(e)) from e


def shard_indices(num_images: int, shard: int, num_shards: int) -> range:
    """The image indices of one shard: disjoint across shards, their union is ``range(num_images)``."""
    return range(shard, num_images, num_shards)


def image_name(index: int) -> str:
    return f"img{index:06d}.png"


def assign_splits(settings: RenderSettings) -> dict[str, list[int]]:
    """Indices per split. Random mode shuffles images; trajectory mode keeps whole sequences in one
    split (frames of one approach are too alike to sit on both sides of a split)."""
    n = settings.num_images
    rng = np.random.default_rng([settings.seed, 0x5EED])
    fracs = [settings.splits[s] for s in SPLITS]
    if settings.poses.mode == "trajectory":
        L = settings.poses.sequence_length
        units = [list(range(s, min(s + L, n))) for s in range(0, n, L)]
    else:
        units = [[i] for i in range(n)]
    order = rng.permutation(len(units))
    bounds = np.rint(np.cumsum(fracs) * n).astype(int)
    out: dict[str, list[int]] = {s: [] for s in SPLITS}
    count = 0
    for u in order:
        split = SPLITS[min(int(np.searchsorted(bounds, count, side="right")), len(SPLITS) - 1)]
        out[split] += units[u]
        count += len(units[u])
    return {s: sorted(v) for s, v in out.items()}


class DatasetRenderer:
    """Renders the images of one shard of a dataset (see the module docstring).

    Args:
        settings: validated settings.
    """

    def __init__(self, settings: RenderSettings) -> None:
        self.s = settings
        self.realistic = settings.look == "realistic"
        self.model = build_model(settings.model, detail=self.realistic and settings.realism.detail)
        rw, rh = settings.render_resolution
        ww, wh = settings.write_resolution
        self.render_camera = Camera(rw, rh, settings.fov_deg)
        self.camera = self.render_camera.scaled(ww, wh)
        centre = (self.model.keypoints_m.min(0) + self.model.keypoints_m.max(0)) / 2
        self.sampler = PoseSampler(
            settings.poses,
            self.camera,
            centre,
            earth=settings.background.earth,
            realism=settings.realism if self.realistic else None,
        )
        self._scene: Scene | None = None
        self._earth = None
        self.root = settings.out_dir
        self.stats: list[tuple[float, float] | None] = []

    @property
    def scene(self) -> Scene:
        if self._scene is None:
            try:
                self._scene = Scene(
                    self.model,
                    self.render_camera,
                    spp=self.s.spp,
                    max_depth=self.s.max_depth,
                    # The realistic look's Earth is analytic (mtlpose.render.earth), not in the scene.
                    background=Background() if self.realistic else self.s.background,
                    variant=self.s.variant,
                    earthshine=self.realistic and self.s.realism.earthshine,
                    texture_seed=self.s.realism.texture_seed,
                )
            except ValueError as e:
                raise RenderConfigError(str(e)) from e
            if self.realistic and not self._scene.jit:
                raise RenderConfigError(
                    "look=realistic needs a JIT variant (llvm_ad_rgb or cuda_ad_rgb), "
                    f"got {self._scene.variant}"
                )
        return self._scene

    @property
    def earth(self):
        if self._earth is None:
            from mtlpose.render.earth import EarthRenderer

            self._earth = EarthRenderer(self.camera, self.s.background.altitude_km, seed=self.s.seed)
        return self._earth

    @property
    def use_window(self) -> bool:
        return self.s.method != "full" and self.s.background.black and self.scene.jit

    def label_path(self, index: int) -> Path:
        return self.root / "labels" / image_name(index).replace(".png", ".json")

    def is_done(self, index: int) -> bool:
        name = image_name(index)
        return (
            self.label_path(index).is_file()
            and (self.root / "images" / name).is_file()
            and (self.root / "masks" / name).is_file()
        )

    def check_settings(self) -> None:
        """Refuse a folder that holds a dataset rendered with other settings."""
        settings_file = self.root / "render_settings.json"
        fp = self.s.fingerprint()
        if settings_file.is_file():
            old = json.loads(settings_file.read_text())
            old.pop(SUMMARY_KEY, None)
            diff = sorted(k for k in set(old) | set(fp) if old.get(k) != fp.get(k))
            if diff:
                raise RenderConfigError(
                    f"{self.root} holds a dataset rendered with other settings ({', '.join(diff)} differ); "
                    "choose another out_dir or delete it"
                )

    def prepare(self) -> None:
        """Create the folders and the dataset-level files (after :meth:`check_settings`)."""
        self.check_settings()
        root, fp = self.root, self.s.fingerprint()
        settings_file = root / "render_settings.json"
        for sub in ("images", "masks", "labels"):
            (root / sub).mkdir(parents=True, exist_ok=True)
        if not settings_file.is_file():
            atomic_write(settings_file, json.dumps(fp, indent=2))
        write_camera(root, CameraInfo.from_camera(self.camera, self.s.render_resolution))
        write_keypoints(root, self.model.keypoint_names, self.model.keypoints_m)

    def labels_of(self, shot: Shot) -> tuple[list[list[float]], list[bool]]:
        uv = project_body_points(self.model.keypoints_m, shot.q, shot.t, self.camera.K).numpy()
        z = (self.model.keypoints_m @ shot.R.T + shot.t)[:, 2]
        W, H = self.camera.width, self.camera.height
        vis = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        return uv.tolist(), vis.tolist()

    def _written_window(self, window: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        """A render-resolution window widened to whole pixels of the written resolution."""
        (rw, rh), (ww, wh) = self.s.render_resolution, self.s.write_resolution
        x0, y0, x1, y1 = window
        return (x0 * ww // rw, y0 * wh // rh, -(-x1 * ww // rw), -(-y1 * wh // rh))

    def _pose(self, index: int):
        """Image ``index``'s shot, posed in the scene: the target's window (render and written
        pixels) and its exact mask."""
        shot = self.sampler.shot(self.s.seed, index)
        self.scene.set_pose(shot.R, shot.t, shot.light)
        (ww, wh) = self.s.write_resolution
        window = self.scene.window(shot.R, shot.t)
        wwin = None if window is None else self._written_window(window)
        return shot, window, wwin, self.scene.mask(ww, wh, wwin)

    def _render(self, index: int) -> tuple[np.ndarray, np.ndarray, Shot]:
        if self.realistic:
            return self._render_realistic(index)
        shot, window, wwin, mask = self._pose(index)
        scene = self.scene
        (rw, rh), (ww, wh) = self.s.render_resolution, self.s.write_resolution
        f = rw // ww
        if self.use_window and wwin is not None and rw == f * ww and rh == f * wh:
            # Only the window is rendered, filtered and tone-mapped; the rest of the frame is black.
            x0, y0, x1, y1 = wwin
            crop = scene.render_window(shot.seed, (x0 * f, y0 * f, x1 * f, y1 * f))
            crop = downsample_area(crop, x1 - x0, y1 - y0) * shot.exposure
            image = np.zeros((wh, ww, 3), np.uint8)
            image[y0:y1, x0:x1] = linear_to_srgb8(crop)
        else:
            linear = scene.render(shot.seed, window if self.use_window else None)
            image = linear_to_srgb8(downsample_area(linear, ww, wh) * shot.exposure)
        image = add_noise(image, shot.noise_std, np.random.default_rng([self.s.seed, index, 2]))
        return image, mask, shot

    def _render_realistic(self, index: int) -> tuple[dict, np.ndarray, Shot]:
        """The linear image of the realistic look: the target in its window at full spp with its
        coverage, composited over the analytic Earth; the camera model runs in :meth:`_develop`."""
        shot, window, wwin, mask = self._pose(index)
        scene = self.scene
        (rw, rh), (ww, wh) = self.s.render_resolution, self.s.write_resolution
        f = rw // ww
        region = None
        if self.s.method == "full" or wwin is None or rw != f * ww or rh != f * wh:
            lin, alpha = scene.render_window(shot.seed, (0, 0, rw, rh), alpha=True)
            lin, alpha = downsample_area(lin, ww, wh), downsample_area(alpha, ww, wh)
        else:
            x0, y0, x1, y1 = wwin
            crop, cover = scene.render_window(shot.seed, (x0 * f, y0 * f, x1 * f, y1 * f), alpha=True)
            lin, alpha = np.zeros((wh, ww, 3), np.float32), np.zeros((wh, ww), np.float32)
            lin[y0:y1, x0:x1] = downsample_area(crop, x1 - x0, y1 - y0)
            alpha[y0:y1, x0:x1] = downsample_area(cover, x1 - x0, y1 - y0)
            region = wwin
        light = shot.light
        if light.earth_in_view:
            region = None
            earth = self.earth.render(
                light.earth_dir_cam, light.earth_spin, -light.direction_cam, light.irradiance
            )
            lin += (1.0 - alpha)[..., None] * earth
        draw = draw_sensor(
            self.s.realism, shot.exposure, shot.noise_std, np.random.default_rng([self.s.seed, index, 4])
        )
        return {"linear": lin, "sensor": draw, "region": region}, mask, shot

    def _develop(self, payload, mask: np.ndarray) -> tuple[np.ndarray, dict]:
        """Final uint8 image and the label's extra fields (realistic look: the camera model)."""
        if not self.realistic:
            return payload, {}
        image = expose(payload["linear"], self.s.realism, payload["sensor"], payload["region"])
        return image, {"sensor": payload["sensor"].to_json()}

    def _record(self, index: int, mask: np.ndarray, shot: Shot, extra_fields: dict | None = None) -> Record:
        kp, vis = self.labels_of(shot)
        name = image_name(index)
        bbox = mask_bbox(mask)
        if bbox is None:
            log.warning("%s: the target covers no pixel centre; written without a bbox", name)
        extra = {"index": index}
        if self.s.poses.mode == "trajectory":
            extra.update(sequence=shot.sequence, frame=shot.frame)
        extra.update(extra_fields or {})
        return Record(
            filename=name,
            q_vbs2tango_true=shot.q.tolist(),
            r_Vo2To_vbs_true=shot.t.tolist(),
            keypoints_px=kp,
            keypoints_visible=vis,
            bbox_xyxy=bbox,
            mask=f"masks/{name}",
            extra=extra,
        )

    def render_image(self, index: int) -> tuple[np.ndarray, np.ndarray, Record]:
        """Render image ``index``.

        Returns:
            (H, W, 3) uint8 RGB and (H, W) bool mask at the written resolution, and its record.
        """
        payload, mask, shot = self._render(index)
        image, extra = self._develop(payload, mask)
        if self.realistic:
            extra.update(self._exposure_fields(image, mask, shot))
        return image, mask, self._record(index, mask, shot, extra)

    def _exposure_fields(self, image: np.ndarray, mask: np.ndarray, shot: Shot) -> dict:
        st = exposure_stats(image, mask)
        self.stats.append(st)
        out = {"earth_in_view": bool(shot.light.earth_in_view)}
        if st is not None:
            out.update(clipped_share=round(st[0], 5), target_mean=round(st[1], 2))
        return out

    def write(self, index: int, image: np.ndarray, mask: np.ndarray, rec: Record) -> None:
        """Write image, mask, then the label (its presence marks the image done)."""
        name = image_name(index)
        write_png(self.root / "images" / name, image, self.s.png_compression, noisy=self.realistic)
        write_png(self.root / "masks" / name, mask.astype(np.uint8) * 255, self.s.png_compression)
        write_label(self.label_path(index), rec)

    def _finish(self, index: int, payload, mask: np.ndarray, shot: Shot) -> None:
        # Runs on the writer thread: the realistic look's camera model overlaps the next render.
        image, extra = self._develop(payload, mask)
        if self.realistic:
            extra.update(self._exposure_fields(image, mask, shot))
        else:
            self.stats.append(exposure_stats(image, mask))
        self.write(index, image, mask, self._record(index, mask, shot, extra))

    def run(self, limit: int | None = None) -> int:
        """Render this shard's missing images (at most ``limit``). Returns the number rendered."""
        self.prepare()
        todo = [
            i
            for i in shard_indices(self.s.num_images, self.s.shard, self.s.num_shards)
            if not self.is_done(i)
        ]
        if limit is not None:
            todo = todo[:limit]
        if not todo:
            return 0
        log.info(
            "rendering %d images (shard %d/%d) with %s, %s, %d spp, %dx%d -> %dx%d",
            len(todo), self.s.shard, self.s.num_shards, self.scene.variant,
            "window + analytic Earth" if self.realistic else "window" if self.use_window else "full frame",
            self.s.spp,
            *self.s.render_resolution, *self.s.write_resolution,
        )  # fmt: skip
        t0 = time.perf_counter()
        self.render_indices(todo, progress=self.s.progress)
        dt = time.perf_counter() - t0
        log.info("rendered %d images in %.1f s (%.1f images/min)", len(todo), dt, 60 * len(todo) / dt)
        log.info("%s", describe(summarise(self.stats[-len(todo) :])))
        return len(todo)

    def render_indices(self, indices, progress: bool = False) -> None:
        """Render and write ``indices`` (no resume check). Labels and files of image i are written
        by a second thread while image i + 1 renders (PNG encoding releases the GIL); at most one
        image is in flight. Dr.Jit's idle worker threads, which would busy-wait for work, exist only
        while a kernel runs (:func:`mtlpose.render.scene.lean_pool`)."""
        from concurrent.futures import ThreadPoolExecutor

        from tqdm import tqdm

        lean = lean_pool() if self.scene.variant.startswith("llvm") else nullcontext()
        with lean, ThreadPoolExecutor(max_workers=1) as pool:
            pending = None
            # a bar on a terminal only (disable=None): a log file gets the render log's lines alone
            for i in tqdm(indices, unit="img", disable=None if progress else True, smoothing=0.1):
                out = self._render(i)
                if pending is not None:
                    pending.result()
                pending = pool.submit(self._finish, i, *out)
            if pending is not None:
                pending.result()

    def complete(self) -> bool:
        return all(self.label_path(i).is_file() for i in range(self.s.num_images))

    def merged(self) -> bool:
        return self.complete() and all((self.root / f"{s}.json").is_file() for s in SPLITS)

    def merge(self) -> dict[str, int]:
        """Write the split files and the contact sheet from the per-image labels."""
        missing = [i for i in range(self.s.num_images) if not self.label_path(i).is_file()]
        if missing:
            raise RuntimeError(
                f"cannot merge {self.root}: {len(missing)} images missing (first: {missing[0]})"
            )
        counts = {}
        every: list[Record] = []
        for split, idx in assign_splits(self.s).items():
            records = [_record(read_label(self.label_path(i))) for i in idx]
            write_split(self.root, split, records)
            counts[split] = len(records)
            every += records
        if self.realistic:
            summary = summarise(
                [
                    None
                    if r.extra.get("clipped_share") is None
                    else (r.extra["clipped_share"], r.extra["target_mean"])
                    for r in every
                ]
            )
            summary["images_with_earth"] = sum(bool(r.extra.get("earth_in_view")) for r in every)
            settings = json.loads((self.root / "render_settings.json").read_text())
            settings[SUMMARY_KEY] = summary
            atomic_write(self.root / "render_settings.json", json.dumps(settings, indent=2))
            log.info(
                "%s; the Earth in view in %d of %d",
                describe(summary),
                summary["images_with_earth"],
                len(every),
            )
        if self.s.contact_sheet > 0:
            every.sort(key=lambda r: r.filename)
            pick = np.linspace(0, len(every) - 1, min(self.s.contact_sheet, len(every))).round().astype(int)
            write_png(
                self.root / "contact_sheet.png",
                contact_sheet(self.root, [every[k] for k in pick], raw_beside=self.realistic),
                6,
            )
        log.info("merged %s: %s", self.root, counts)
        return counts


def _record(d: dict) -> Record:
    known = {
        "filename",
        "q_vbs2tango_true",
        "r_Vo2To_vbs_true",
        "keypoints_px",
        "keypoints_visible",
        "bbox_xyxy",
        "mask",
    }
    return Record(**{k: d.get(k) for k in known}, extra={k: v for k, v in d.items() if k not in known})


def render_dataset(settings: RenderSettings, merge_only: bool = False) -> DatasetRenderer:
    """Render (this shard of) a dataset, resuming where a previous run stopped, then merge if complete."""
    r = DatasetRenderer(settings)
    if r.merged() and Path(settings.out_dir / "render_settings.json").is_file():
        r.check_settings()
        log.info("dataset %s is complete (%d images): nothing to do", settings.out_dir, settings.num_images)
        return r
    if not merge_only:
        r.run()
    else:
        r.prepare()
    if settings.merge and r.complete():
        r.merge()
    elif settings.merge:
        log.info("shard %d done; the merge runs once every shard has finished", settings.shard)
    return r


def settings_from_config(cfg: dict | DictConfig) -> RenderSettings:
    """Build :class:`RenderSettings` from the ``mtlpose-render`` config (a plain dict or a
    DictConfig), checked against the schema :class:`mtlpose.render.config.RenderConfig`.

    Raises:
        RenderConfigError: an unknown option, a value of the wrong type or one that cannot work;
            the message names the option.
    """
    try:
        c: RenderConfig = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(RenderConfig), cfg))
    except OmegaConfBaseException as e:
        raise RenderConfigError(_schema_error(e)) from None
    try:
        return _settings(c)
    except RenderConfigError:
        raise
    except ValueError as e:
        raise RenderConfigError(str(e)) from e


def _settings(c: RenderConfig) -> RenderSettings:
    p, traj, bg, sun, sensor = c.poses, c.poses.trajectory, c.background, c.sun, c.sensor
    poses = PoseConfig(
        mode=c.mode,
        range_m=_fixed("poses.range_m", p.range_m, 2),
        center_margin=p.center_margin,
        attitude_spread_deg=p.attitude_spread_deg,
        attitude_nominal=_fixed("poses.attitude_nominal", p.attitude_nominal, 4),
        sequence_length=traj.sequence_length,
        start_range_m=traj.start_range_m,
        end_range_m=traj.end_range_m,
        tumble_deg_per_frame=_fixed("poses.trajectory.tumble_deg_per_frame", traj.tumble_deg_per_frame, 2),
        orbit_deg=_fixed("poses.trajectory.orbit_deg", traj.orbit_deg, 2),
        sun_max_phase_deg=sun.max_phase_deg,
        irradiance=_fixed("sun.irradiance", sun.irradiance, 2),
        earth_probability=bg.earth_probability,
        altitude_km=bg.altitude_km,
        exposure_stops=sensor.exposure_stops,
        noise_std=_fixed("sensor.noise_std", sensor.noise_std, 2),
    )
    realism = Realism(
        **{**asdict(c.realistic), "defocus_px": _fixed("realistic.defocus_px", c.realistic.defocus_px, 2)}
    )
    render = _pair("resolution.render", c.resolution.render)
    write = _pair("resolution.write", c.resolution.write)
    cam = c.camera
    if cam.focal_mm is not None or cam.pixel_pitch_um is not None:
        if cam.focal_mm is None or cam.pixel_pitch_um is None:
            raise RenderConfigError("camera.focal_mm and camera.pixel_pitch_um must be given together")
        # The system is defined by FOV + resolution; a lens spec must agree with it.
        Camera.check_focal(float(cam.fov_deg), render[0], cam.focal_mm, cam.pixel_pitch_um)
    return RenderSettings(
        out_dir=Path(c.out_dir),
        num_images=c.num_images,
        seed=c.seed,
        render_resolution=render,
        write_resolution=write,
        fov_deg=float(cam.fov_deg),
        spp=c.spp,
        max_depth=c.max_depth,
        variant=c.variant,
        method=c.method,
        poses=poses,
        background=Background(**asdict(bg)),
        model=asdict(c.model),
        splits=asdict(c.splits),
        shard=c.shard,
        num_shards=c.num_shards,
        merge=c.merge,
        png_compression=c.png_compression,
        contact_sheet=c.contact_sheet,
        progress=c.progress,
        look=c.look,
        realism=realism,
    )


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


def _fixed(key: str, values: list, n: int) -> tuple:
    if len(values) != n:
        raise RenderConfigError(f"{key} must have {n} values, got {list(values)}")
    return tuple(values)


def _pair(key: str, x) -> tuple[int, int]:
    """``resolution.*``: an integer (square) or [W, H]."""
    wh = (x, x) if not isinstance(x, list | tuple) else tuple(x)
    if len(wh) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in wh):
        raise RenderConfigError(f"{key} must be an integer or [W, H] of integers, got {x!r}")
    return wh
