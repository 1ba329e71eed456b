"""Rendering a dataset: shards, resume, labels, and the merge into split files.

Layout written (every name from ``mtlpose.data.format``)::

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

import logging
import time
from contextlib import nullcontext

import numpy as np

from mtlpose.data import format as fmt
from mtlpose.data.format import SPLITS, CameraInfo, Record, RenderInfo
from mtlpose.geometry import Camera, project_body_points
from mtlpose.render.config import ModelConf, RenderConfig, RenderConfigError
from mtlpose.render.look import SensorDraw, describe, draw_sensor, expose, exposure_stats, summarise
from mtlpose.render.poses import PoseSampler, Shot
from mtlpose.render.scene import Lighting, Scene, lean_pool
from mtlpose.render.tango import Model, cad_model, tango_model
from mtlpose.render.writer import (
    add_noise,
    contact_sheet,
    downsample_area,
    linear_to_srgb8,
    mask_bbox,
    write_png,
)

log = logging.getLogger(__name__)


def build_model(spec: ModelConf, detail: bool = False) -> Model:
    if spec.kind == "tango":
        return tango_model(detail=detail)
    try:
        return cad_model(list(spec.parts), spec.keypoints or "", float(spec.scale))
    except ValueError as e:
        raise RenderConfigError(str(e)) from e


def shard_indices(num_images: int, shard: int, num_shards: int) -> range:
    """The image indices of one shard: disjoint across shards, their union is ``range(num_images)``."""
    return range(shard, num_images, num_shards)


def assign_splits(settings: RenderConfig) -> dict[str, list[int]]:
    """Indices per split. Random mode shuffles images; trajectory mode keeps whole sequences in one
    split (frames of one approach are too alike to sit on both sides of a split)."""
    n = settings.num_images
    rng = np.random.default_rng([settings.seed, 0x5EED])
    fracs = [getattr(settings.splits, s) for s in SPLITS]
    if settings.mode == "trajectory":
        L = settings.poses.trajectory.sequence_length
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
        settings: checked settings.
    """

    def __init__(self, settings: RenderConfig) -> None:
        self.s = settings
        self.realistic = settings.look == "realistic"
        self.model = build_model(settings.model, detail=self.realistic and settings.realistic.detail)
        (rw, rh), (ww, wh) = settings.resolution.render, settings.resolution.write
        self.render_camera = Camera(rw, rh, float(settings.camera.fov_deg))
        self.camera = self.render_camera.scaled(ww, wh)
        centre = (self.model.keypoints_m.min(0) + self.model.keypoints_m.max(0)) / 2
        self.sampler = PoseSampler(settings, self.camera, centre)
        self._scene: Scene | None = None
        self._earth = None
        self.root = settings.out_dir
        self.stats: list[tuple[float, float] | None] = []

    @property
    def scene(self) -> Scene:
        if self._scene is None:
            bg, realism = self.s.background, self.s.realistic
            try:
                self._scene = Scene(
                    self.model,
                    self.render_camera,
                    spp=self.s.spp,
                    max_depth=self.s.max_depth,
                    variant=self.s.variant,
                    stars=(bg.star_count, bg.star_brightness) if bg.stars else None,
                    earthshine=self.realistic and realism.earthshine,
                    texture_seed=realism.texture_seed,
                )
            except ValueError as e:
                raise RenderConfigError(str(e)) from e
            if (self.realistic or bg.earth) and not self._scene.jit:
                # The target's coverage (window rendering) and the Earth (one Dr.Jit kernel) need one.
                need = "look=realistic" if self.realistic else "background.earth"
                raise RenderConfigError(
                    f"{need} needs a JIT variant (llvm_ad_rgb or cuda_ad_rgb), got {self._scene.variant}"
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
        """Whether the simple look renders only the target's window (black space, a JIT variant)."""
        return self.s.method != "full" and not self.s.background.stars and self.scene.jit

    def label_path(self, index: int):
        return fmt.label_path(self.root, fmt.image_name(index))

    def is_done(self, index: int) -> bool:
        name = fmt.image_name(index)
        return (
            self.label_path(index).is_file()
            and (fmt.image_dir(self.root) / name).is_file()
            and (self.root / fmt.mask_name(name)).is_file()
        )

    def check_settings(self) -> None:
        """Refuse a folder that holds a dataset rendered with other settings."""
        old, fp = fmt.read_render_settings(self.root), self.s.fingerprint()
        if old is not None:
            diff = sorted(k for k in set(old) | set(fp) if old.get(k) != fp.get(k))
            if diff:
                raise RenderConfigError(
                    f"{self.root} holds a dataset rendered with other settings ({', '.join(diff)} differ); "
                    "choose another out_dir or delete it"
                )

    def prepare(self) -> None:
        """Create the folders and the dataset-level files (after :meth:`check_settings`)."""
        self.check_settings()
        root = self.root
        for sub in (fmt.IMAGES, fmt.MASKS, fmt.LABELS):
            (root / sub).mkdir(parents=True, exist_ok=True)
        if fmt.read_render_settings(root) is None:
            fmt.write_render_settings(root, self.s.fingerprint())
        fmt.write_camera(root, CameraInfo.from_camera(self.camera, self.s.resolution.render))
        fmt.write_keypoints(root, self.model.keypoint_names, self.model.keypoints_m)

    def labels_of(self, shot: Shot) -> tuple[list[list[float]], list[bool]]:
        uv = project_body_points(self.model.keypoints_m, shot.q, shot.t, self.camera.K).numpy()
        z = (self.model.keypoints_m @ shot.R.T + shot.t)[:, 2]
        W, H = self.camera.width, self.camera.height
        vis = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        return uv.tolist(), vis.tolist()

    def _written_window(self, window: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        """A render-resolution window widened to whole pixels of the written resolution."""
        (rw, rh), (ww, wh) = self.s.resolution.render, self.s.resolution.write
        x0, y0, x1, y1 = window
        return (x0 * ww // rw, y0 * wh // rh, -(-x1 * ww // rw), -(-y1 * wh // rh))

    def _pose(self, index: int):
        """Image ``index``'s shot, posed in the scene: the target's window (render and written
        pixels) and its exact mask."""
        shot = self.sampler.shot(self.s.seed, index)
        self.scene.set_pose(shot.R, shot.t, shot.light)
        (ww, wh) = self.s.resolution.write
        window = self.scene.window(shot.R, shot.t)
        wwin = None if window is None else self._written_window(window)
        return shot, window, wwin, self.scene.mask(ww, wh, wwin)

    def _render(self, index: int) -> tuple[np.ndarray, np.ndarray, Shot]:
        if self.realistic:
            return self._render_realistic(index)
        shot, window, wwin, mask = self._pose(index)
        if shot.light.earth_in_view:
            lin, alpha, _ = self._covered(shot, wwin)
            image = linear_to_srgb8(self._over_earth(lin, alpha, shot.light) * shot.exposure)
        else:
            image = self._render_simple(shot, window, wwin)
        image = add_noise(image, shot.noise_std, np.random.default_rng([self.s.seed, index, 2]))
        return image, mask, shot

    def _render_simple(self, shot: Shot, window, wwin) -> np.ndarray:
        """The simple look in black space or under the stars, as first written: the linear image times
        the exposure, clipped and quantised."""
        scene = self.scene
        (rw, rh), (ww, wh) = self.s.resolution.render, self.s.resolution.write
        f = rw // ww
        if self.use_window and wwin is not None and rw == f * ww and rh == f * wh:
            # Only the window is rendered, filtered and tone-mapped; the rest of the frame is black.
            x0, y0, x1, y1 = wwin
            crop = scene.render_window(shot.seed, (x0 * f, y0 * f, x1 * f, y1 * f))
            crop = downsample_area(crop, x1 - x0, y1 - y0) * shot.exposure
            image = np.zeros((wh, ww, 3), np.uint8)
            image[y0:y1, x0:x1] = linear_to_srgb8(crop)
            return image
        linear = scene.render(shot.seed, window if self.use_window else None)
        return linear_to_srgb8(downsample_area(linear, ww, wh) * shot.exposure)

    def _covered(self, shot: Shot, wwin):
        """The target's linear radiance and coverage at the written resolution (the star field, where
        there is one, in the radiance), and the region that holds every lit pixel (None: the frame).
        The target's window is rendered at full spp where it allows, else the whole frame."""
        scene = self.scene
        (rw, rh), (ww, wh) = self.s.resolution.render, self.s.resolution.write
        f = rw // ww
        if self.s.method == "full" or self.s.background.stars or wwin is None or rw != f * ww or rh != f * wh:
            lin, alpha = scene.render_window(shot.seed, (0, 0, rw, rh), alpha=True)
            return downsample_area(lin, ww, wh), downsample_area(alpha, ww, wh), None
        x0, y0, x1, y1 = wwin
        crop, cover = scene.render_window(shot.seed, (x0 * f, y0 * f, x1 * f, y1 * f), alpha=True)
        lin, alpha = np.zeros((wh, ww, 3), np.float32), np.zeros((wh, ww), np.float32)
        lin[y0:y1, x0:x1] = downsample_area(crop, x1 - x0, y1 - y0)
        alpha[y0:y1, x0:x1] = downsample_area(cover, x1 - x0, y1 - y0)
        return lin, alpha, wwin

    def _over_earth(self, lin: np.ndarray, alpha: np.ndarray, light: Lighting) -> np.ndarray:
        """The target's radiance composited over the Earth in view (in place)."""
        args = (light.earth_dir_cam, light.earth_spin, -light.direction_cam, light.irradiance)
        if self.s.background.stars:
            earth, cover = self.earth.render(*args, return_cover=True)
            # The disc hides the stars behind it where the target does not (a star behind one of the
            # target's edge pixels stays: starlight is a few texels of the frame).
            lin *= np.where(alpha > 0, 1.0, 1.0 - cover)[..., None]
        else:
            earth = self.earth.render(*args)
        lin += (1.0 - alpha)[..., None] * earth
        return lin

    def _render_realistic(self, index: int) -> tuple[dict, np.ndarray, Shot]:
        """The linear image of the realistic look: the target in its window at full spp with its
        coverage, composited over the analytic Earth; the camera model runs in :meth:`_develop`."""
        shot, _, wwin, mask = self._pose(index)
        lin, alpha, region = self._covered(shot, wwin)
        if shot.light.earth_in_view:
            region = None
            lin = self._over_earth(lin, alpha, shot.light)
        draw = draw_sensor(
            self.s.realistic, shot.exposure, shot.noise_std, np.random.default_rng([self.s.seed, index, 4])
        )
        return {"linear": lin, "sensor": draw, "region": region}, mask, shot

    def _develop(self, payload) -> tuple[np.ndarray, SensorDraw | None]:
        """Final uint8 image and the camera's draws (realistic look: the camera model)."""
        if not self.realistic:
            return payload, None
        draw = payload["sensor"]
        return expose(payload["linear"], self.s.realistic, draw, payload["region"]), draw

    def _record(self, index: int, payload, mask: np.ndarray, shot: Shot) -> tuple[np.ndarray, Record]:
        """The final image and its record; the image's exposure statistics join :attr:`stats`."""
        image, sensor = self._develop(payload)
        name = fmt.image_name(index)
        bbox = mask_bbox(mask)
        if bbox is None:
            log.warning("%s: the target covers no pixel centre; written without a bbox", name)
        info = RenderInfo(index)
        if self.s.mode == "trajectory":
            info.sequence, info.frame = shot.sequence, shot.frame
        st = exposure_stats(image, mask)
        self.stats.append(st)
        if self.realistic:
            info.sensor, info.earth_in_view = sensor.to_json(), bool(shot.light.earth_in_view)
            if st is not None:
                info.clipped_share, info.target_mean = round(st[0], 5), round(st[1], 2)
        kp, vis = self.labels_of(shot)
        rec = Record(
            filename=name,
            q_vbs2tango_true=shot.q.tolist(),
            r_Vo2To_vbs_true=shot.t.tolist(),
            keypoints_px=kp,
            keypoints_visible=vis,
            bbox_xyxy=bbox,
            mask=fmt.mask_name(name),
            extra=info.to_json(),
        )
        return image, rec

    def render_image(self, index: int) -> tuple[np.ndarray, np.ndarray, Record]:
        """Render image ``index``.

        Returns:
            (H, W, 3) uint8 RGB and (H, W) bool mask at the written resolution, and its record.
        """
        payload, mask, shot = self._render(index)
        image, rec = self._record(index, payload, mask, shot)
        return image, mask, rec

    def write(self, image: np.ndarray, mask: np.ndarray, rec: Record) -> None:
        """Write image, mask, then the label (its presence marks the image done)."""
        write_png(
            fmt.image_dir(self.root) / rec.filename, image, self.s.png_compression, noisy=self.realistic
        )
        write_png(self.root / rec.mask, mask.astype(np.uint8) * 255, self.s.png_compression)
        fmt.write_label(self.root, rec)

    def _finish(self, index: int, payload, mask: np.ndarray, shot: Shot) -> None:
        # Runs on the writer thread: the realistic look's camera model overlaps the next render.
        image, rec = self._record(index, payload, mask, shot)
        self.write(image, mask, rec)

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
            *self.s.resolution.render, *self.s.resolution.write,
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
        return self.complete() and all(fmt.split_path(self.root, s).is_file() for s in SPLITS)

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
            records = [fmt.read_label(self.root, fmt.image_name(i)) for i in idx]
            fmt.write_split(self.root, split, records)
            counts[split] = len(records)
            every += records
        if self.realistic:
            self._write_exposure_summary([RenderInfo.of(r) for r in every])
        if self.s.contact_sheet > 0:
            every.sort(key=lambda r: r.filename)
            pick = np.linspace(0, len(every) - 1, min(self.s.contact_sheet, len(every))).round().astype(int)
            write_png(
                self.root / fmt.CONTACT_SHEET,
                contact_sheet(self.root, [every[k] for k in pick], raw_beside=self.realistic),
                6,
            )
        log.info("merged %s: %s", self.root, counts)
        return counts

    def _write_exposure_summary(self, infos: list[RenderInfo]) -> None:
        """The realistic look's exposure over the whole dataset, into the settings file."""
        stats = [None if i.clipped_share is None else (i.clipped_share, i.target_mean) for i in infos]
        summary = summarise(stats)
        summary["images_with_earth"] = sum(bool(i.earth_in_view) for i in infos)
        fmt.write_render_settings(self.root, fmt.read_render_settings(self.root), summary)
        log.info(
            "%s; the Earth in view in %d of %d", describe(summary), summary["images_with_earth"], len(infos)
        )


def render_dataset(settings: RenderConfig, merge_only: bool = False) -> DatasetRenderer:
    """Render (this shard of) a dataset, resuming where a previous run stopped, then merge if complete."""
    r = DatasetRenderer(settings)
    if r.merged() and fmt.read_render_settings(settings.out_dir) is not None:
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
