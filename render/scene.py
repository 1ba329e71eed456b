"""The Mitsuba scene: loaded once, then moved per image through ``mi.traverse``.

The target stays at the identity in its body frame; each image places the camera at the inverse of
the label pose and the sun around it, so no image recompiles a kernel. The scene holds the target,
its lights and the optional star field; the Earth is drawn apart (:mod:`mtlpose.render.earth`).

Convention:
    Poses and directions are in the OpenCV camera frame (``mtlpose.geometry``). Mitsuba's camera
    looks along +z with x left and y up, so the sensor gets ``T_body_from_cam @ diag(-1, -1, 1, 1)``;
    with the principal point at W/2 the rendered pixel of a point is ``floor(K p / z)``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from mtlpose.geometry import Camera
from mtlpose.render.tango import MATERIALS, Model
from mtlpose.render.variant import select_variant

log = logging.getLogger(__name__)

# Far beyond any target (<= ~50 m); the reference renders of the simple look were made with it.
FAR_CLIP_M = 8000.0
_FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])


# Dr.Jit's thread pool size while a render loop runs inside lean_pool(), else None.
_LEAN_SIZE: int | None = None


@contextmanager
def lean_pool() -> Iterator[None]:
    """Keep Dr.Jit's thread pool without workers between kernels while a render loop runs.

    An idle worker of the pool polls for new work half a million times (tens of ms) before it
    sleeps, so after every kernel it holds a core that the next kernel's tracing (one thread) and a
    writer thread need. Inside this context the pool shrinks to the calling thread and regains its
    size only around a kernel's launch and the read of its results (:func:`kernel_threads`, about
    0.1 ms per kernel); the results do not depend on the number of threads.
    """
    global _LEAN_SIZE
    import drjit as dr

    size = dr.thread_count()
    if _LEAN_SIZE is not None or size <= 1:
        yield
        return
    _LEAN_SIZE = size
    dr.set_thread_count(1)
    try:
        yield
    finally:
        _LEAN_SIZE = None
        dr.set_thread_count(size)


@contextmanager
def kernel_threads() -> Iterator[None]:
    """Around a kernel's launch and the read of its results: the pool at its size (see
    :func:`lean_pool`; outside it, nothing changes)."""
    size = _LEAN_SIZE
    if size is None:
        yield
        return
    import drjit as dr

    dr.set_thread_count(size)
    try:
        yield
    finally:
        dr.set_thread_count(1)


@dataclass(frozen=True)
class Lighting:
    """Sun placed per image, in the camera frame.

    Attributes:
        direction_cam: (3,) unit vector, the direction the light travels.
        irradiance: sun irradiance (Mitsuba units; about 3 gives a mid-grey gold bus).
        earth_dir_cam: (3,) unit vector to the Earth's centre, or None for no Earth. The realistic
            look sets it in every image, in view or not, for the Earth's light on the target.
        earth_spin: (3, 3) rotation of the Earth's surface (varies the continents seen).
        earth_in_view: whether the Earth is in the frame.
        earthshine: irradiance of the Earth's reflected sunlight on the target (realistic look).
    """

    direction_cam: np.ndarray
    irradiance: float
    earth_dir_cam: np.ndarray | None = None
    earth_spin: np.ndarray | None = None
    earth_in_view: bool = False
    earthshine: float = 0.0


def _mesh(mi, part, scale: float, materials: dict[str, dict]):
    bsdf = mi.load_dict(materials[part.material])
    if part.file is not None:
        kind = "obj" if part.file.suffix.lower() == ".obj" else "ply"
        try:
            return mi.load_dict(
                {
                    "type": kind,
                    "filename": str(part.file),
                    "face_normals": True,
                    "to_world": mi.ScalarTransform4f().scale(scale),
                    "bsdf": bsdf,
                }
            )
        except Exception as e:  # Mitsuba raises RuntimeError or ValueError with a parser message
            raise ValueError(f"cannot load CAD file {part.file}: {str(e).splitlines()[-1]}") from e
    props = mi.Properties()
    props["bsdf"] = bsdf
    if part.material == "emitter":
        props["emitter"] = mi.load_dict({"type": "area", "radiance": 1.0})
    textured = part.uv is not None
    mesh = mi.Mesh(part.name, len(part.vertices), len(part.faces), props=props, has_vertex_texcoords=textured)
    p = mi.traverse(mesh)
    # The buffer types differ per variant (JIT Float vs scalar ArrayXf): reuse the mesh's own.
    p["vertex_positions"] = type(p["vertex_positions"])(
        np.ascontiguousarray(part.vertices * scale, np.float32).ravel()
    )
    p["faces"] = type(p["faces"])(np.ascontiguousarray(part.faces, np.uint32).ravel())
    if textured:
        p["vertex_texcoords"] = type(p["vertex_texcoords"])(np.ascontiguousarray(part.uv, np.float32).ravel())
    p.update()
    return mesh


def star_map(count: int, height: int = 1024, seed: int = 11) -> np.ndarray:
    """(H, 2H, 3) float32 equirectangular map with ``count`` single-texel stars of random brightness."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, 2 * height, 3), np.float32)
    z = rng.uniform(-1, 1, count)
    phi = rng.uniform(0, 2 * np.pi, count)
    i = np.minimum((np.arccos(z) / np.pi * height).astype(int), height - 1)
    j = np.minimum((phi / (2 * np.pi) * 2 * height).astype(int), 2 * height - 1)
    # Equal-area texels would need a sin(theta) correction: a texel's solid angle shrinks at the poles.
    weight = 1.0 / np.maximum(np.sin((i + 0.5) / height * np.pi), 0.05)
    # Magnitudes spread over 7.5 (3 decades): most stars faint, a few bright.
    flux = 10 ** rng.uniform(-3, 0, count) * weight
    tint = rng.uniform(0.8, 1.0, (count, 3))
    img[i, j] = flux[:, None] * tint
    return img


def _perspective(
    fov_deg: float, width: int, height: int, pixel_format: str, spp: int, jitter: bool = True
) -> dict:
    """A Mitsuba perspective sensor at the camera's FOV; without ``jitter`` a stratified sampler puts
    its one sample per pixel at the pixel centre (the scalar variants' masks)."""
    sampler = {"type": "independent", "sample_count": spp}
    if not jitter:
        sampler = {"type": "stratified", "sample_count": spp, "jitter": False}
    return {
        "type": "perspective",
        "fov": fov_deg,
        "fov_axis": "x",
        "near_clip": 0.01,
        "far_clip": FAR_CLIP_M,
        "film": {
            "type": "hdrfilm",
            "width": width,
            "height": height,
            "pixel_format": pixel_format,
            "rfilter": {"type": "box"},
            "sample_border": False,
        },
        "sampler": sampler,
    }


def look_at_matrix(direction: np.ndarray) -> np.ndarray:
    """(4, 4) rotation whose +z axis is ``direction`` (the frame Mitsuba's directional emitter uses)."""
    z = direction / np.linalg.norm(direction)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, y, z], axis=1)
    return m


class Scene:
    """A loaded Mitsuba scene of one target, rendered at a fixed resolution.

    Args:
        model: the target (procedural Tango or CAD parts).
        camera: the camera at the render resolution.
        spp: samples per pixel (> 0).
        max_depth: path length of the path tracer.
        variant: Mitsuba variant or ``auto`` (see :func:`mtlpose.render.variant.select_variant`).
        stars: ``(count, brightness)`` of a star field (an environment map of point-like stars), or
            None for black space.
        earthshine: add a second directional light, the Earth's reflected sunlight (realistic look).
        texture_seed: seed of the textured materials of a detailed model.
    """

    def __init__(
        self,
        model: Model,
        camera: Camera,
        *,
        spp: int,
        max_depth: int = 4,
        variant: str = "auto",
        stars: tuple[int, float] | None = None,
        earthshine: bool = False,
        texture_seed: int = 0,
    ) -> None:
        if spp <= 0:
            raise ValueError(f"spp must be a positive integer, got {spp}")
        self.variant = select_variant(variant)
        import drjit as dr
        import mitsuba as mi

        self.mi, self.dr = mi, dr
        self.jit = not self.variant.startswith("scalar")
        self.model, self.camera, self.spp, self.earthshine = model, camera, spp, earthshine
        d = {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": max_depth},
            "sensor": _perspective(camera.fov_deg, camera.width, camera.height, "rgb", spp),
            "sun": {"type": "directional", "direction": [0.0, 0.0, 1.0], "irradiance": 1.0},
        }
        if earthshine:
            d["earthshine"] = {"type": "directional", "direction": [0.0, 0.0, 1.0], "irradiance": 0.0}
        materials = dict(MATERIALS)
        if model.info.get("detail"):
            from mtlpose.render.materials import realistic_materials

            materials.update(realistic_materials(mi, texture_seed))
        for part in model.parts:
            d[part.name] = _mesh(mi, part, model.scale, materials)
        if stars is not None:
            d["stars"] = {
                "type": "envmap",
                "bitmap": mi.Bitmap(star_map(stars[0])),
                "scale": stars[1],
                # Starlight is negligible on the target: keep light sampling on the sun.
                "sampling_weight": 0.01,
            }
        self.scene = mi.load_dict(d)
        self.sensor = self.scene.sensors()[0]
        self.integrator = self.scene.integrator()
        self.params = mi.traverse(self.scene)
        self.vertices_m = self._vertices()
        self._scalar_mask = None

    def _vertices(self) -> np.ndarray:
        """(V, 3) all target vertices in the body frame (bounds the silhouette for window rendering)."""
        vs = []
        for shape in self.scene.shapes():
            if not shape.is_mesh():
                continue
            vs.append(np.array(self.mi.traverse(shape)["vertex_positions"]).reshape(-1, 3))
        return np.concatenate(vs)

    def set_pose(self, R: np.ndarray, t: np.ndarray, light: Lighting) -> None:
        """Place camera and lights for a label pose ``p_cam = R p_body + t`` (R (3, 3), t (3,) m)."""
        mi = self.mi
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R.T, -R.T @ t  # body from camera
        self.params["sensor.to_world"] = mi.ScalarTransform4f((T @ _FLIP).tolist())
        sun = look_at_matrix(R.T @ np.asarray(light.direction_cam, float))
        self.params["sun.to_world"] = mi.ScalarTransform4f(sun.tolist())
        self.params["sun.irradiance.value"] = float(light.irradiance)
        if self.earthshine:
            e = light.earth_dir_cam if light.earth_dir_cam is not None else np.array([0.0, 0.0, -1.0])
            # The Earth's light travels from the Earth's centre towards the target.
            self.params["earthshine.to_world"] = mi.ScalarTransform4f(
                look_at_matrix(R.T @ -np.asarray(e, float)).tolist()
            )
            self.params["earthshine.irradiance.value"] = float(light.earthshine)
        self.params.update()

    def window(self, R: np.ndarray, t: np.ndarray, margin_px: int = 2) -> tuple[int, int, int, int] | None:
        """Pixel window ``(x0, y0, x1, y1)`` (exclusive end) at render resolution that holds every
        pixel the target can touch, from the projected vertices; None when it spans the frame or a
        vertex lies behind the camera."""
        p = self.vertices_m @ R.T + t
        if np.any(p[:, 2] <= 0.02):
            return None
        uv = p[:, :2] / p[:, 2:] @ np.diag([self.camera.fx, self.camera.fy]) + [
            self.camera.width / 2,
            self.camera.height / 2,
        ]
        W, H = self.camera.width, self.camera.height
        x0 = int(np.clip(np.floor(uv[:, 0].min()) - margin_px, 0, W))
        y0 = int(np.clip(np.floor(uv[:, 1].min()) - margin_px, 0, H))
        x1 = int(np.clip(np.floor(uv[:, 0].max()) + 1 + margin_px, 0, W))
        y1 = int(np.clip(np.floor(uv[:, 1].max()) + 1 + margin_px, 0, H))
        return x0, y0, x1, y1

    def render(self, seed: int, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Render the current pose.

        Args:
            seed: sampler seed (the same seed and pose give the same pixels on the same variant).
            window: render only these pixels (black background only; JIT variants only); the rest
                of the frame is exactly 0, as it would be in a full render of black space.

        Returns:
            (H, W, 3) float32 linear RGB radiance at the render resolution.
        """
        if window is None or not self.jit:
            with kernel_threads():
                return np.array(self.mi.render(self.scene, spp=self.spp, seed=seed), dtype=np.float32)
        x0, y0, x1, y1 = window
        img = np.zeros((self.camera.height, self.camera.width, 3), np.float32)
        img[y0:y1, x0:x1] = self.render_window(seed, window)
        return img

    def render_window(self, seed: int, window: tuple[int, int, int, int], alpha: bool = False):
        """Render only ``window`` ``(x0, y0, x1, y1)`` (JIT variants, black background).

        Args:
            seed: sampler seed.
            window: the pixels to render.
            alpha: also return the target's coverage (share of each pixel's samples that hit it).

        Returns:
            (y1 - y0, x1 - x0, 3) float32 linear RGB, the same estimator as a full render's pixels;
            with ``alpha`` also (y1 - y0, x1 - x0) float32 coverage in [0, 1].
        """
        x0, y0, x1, y1 = window
        if x1 <= x0 or y1 <= y0:
            empty = np.zeros((max(0, y1 - y0), max(0, x1 - x0), 3), np.float32)
            return (empty, empty[..., 0]) if alpha else empty
        if alpha:
            return self._render_window_alpha(seed, x0, y0, x1 - x0, y1 - y0)
        return self._render_window(seed, x0, y0, x1 - x0, y1 - y0)

    def _window_radiance(self, seed: int, x0: int, y0: int, w: int, h: int):
        """Radiance of ``spp`` camera rays per pixel of the window (and the rays), one kernel for
        every window: opaque scalars, so a new window size does not recompile."""
        mi, dr = self.mi, self.dr
        spp, n = self.spp, w * h * self.spp
        sampler = self.sensor.sampler().clone()
        sampler.set_sample_count(spp)
        sampler.seed(dr.opaque(mi.UInt32, seed), n)
        idx = dr.arange(mi.UInt32, n) // dr.opaque(mi.UInt32, spp)
        wo = dr.opaque(mi.UInt32, w)
        px = mi.Float(idx % wo + dr.opaque(mi.UInt32, x0))
        py = mi.Float(idx // wo + dr.opaque(mi.UInt32, y0))
        res = mi.ScalarVector2f(self.camera.width, self.camera.height)
        ray, weight = self.sensor.sample_ray(
            0.0, sampler.next_1d(), (mi.Point2f(px, py) + sampler.next_2d()) / res, sampler.next_2d()
        )
        L, _, _ = self.integrator.sample(self.scene, sampler, ray, None, True)
        L = mi.Color3f(L) * weight
        return L, ray

    def _render_window_alpha(self, seed: int, x0: int, y0: int, w: int, h: int):
        # The same rays and samples as _render_window, plus each ray's coverage.
        mi, dr, spp = self.mi, self.dr, self.spp
        L, ray = self._window_radiance(seed, x0, y0, w, h)
        # Coverage from the camera ray itself (the integrator's own validity flag also counts rays
        # that only miss after a bounce); the scene holds only the target.
        hit = mi.Float(self.scene.ray_test(ray))
        with kernel_threads():
            dr.eval(L, hit)
            sums = [dr.block_sum(L[c], spp) for c in range(3)] + [dr.block_sum(hit, spp)]
            dr.eval(*sums)
            out = np.stack([np.array(c) for c in sums], -1) * (1.0 / spp)
        out = out.reshape(h, w, 4).astype(np.float32)
        return out[..., :3], out[..., 3]

    def _render_window(self, seed: int, x0: int, y0: int, w: int, h: int) -> np.ndarray:
        # mi.render with a film crop recompiles for every new crop size; calling the integrator on
        # the window's rays with opaque scalars compiles one kernel for all windows.
        dr, spp = self.dr, self.spp
        L, _ = self._window_radiance(seed, x0, y0, w, h)
        with kernel_threads():
            dr.eval(L)
            # One evaluation for the three channel sums (np.array per channel would launch three).
            sums = [dr.block_sum(L[c], spp) for c in range(3)]
            dr.eval(*sums)
            out = np.stack([np.array(c) for c in sums], -1) * (1.0 / spp)
        return out.reshape(h, w, 3).astype(np.float32)

    def mask(self, width: int, height: int, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Exact binary mask of the target at ``width`` x ``height`` (same FOV), one ray per pixel
        centre.

        Args:
            width, height: mask resolution.
            window: ``(x0, y0, x1, y1)`` in mask pixels outside which the target cannot be (see
                :meth:`window`); only its rays are cast.

        Returns:
            (height, width) bool.
        """
        if not self.jit:
            return self._mask_scalar(width, height)
        mi, dr = self.mi, self.dr
        x0, y0, x1, y1 = window if window is not None else (0, 0, width, height)
        out = np.zeros((height, width), bool)
        w, h = x1 - x0, y1 - y0
        if w <= 0 or h <= 0:
            return out
        # Opaque scalars: one kernel for every window size and offset.
        j = dr.arange(mi.UInt32, w * h)
        wo = dr.opaque(mi.UInt32, w)
        px = mi.Float(j % wo + dr.opaque(mi.UInt32, x0)) + 0.5
        py = mi.Float(j // wo + dr.opaque(mi.UInt32, y0)) + 0.5
        pos = mi.Point2f(px * dr.opaque(mi.Float, 1.0 / width), py * dr.opaque(mi.Float, 1.0 / height))
        ray, _ = self.sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
        hit = self.scene.ray_test(ray)
        with kernel_threads():
            out[y0:y1, x0:x1] = np.array(hit, dtype=bool).reshape(h, w)
        return out

    def _mask_scalar(self, width: int, height: int) -> np.ndarray:
        # Scalar variants cannot cast rays in bulk from Python: render a depth AOV through a
        # second sensor whose one sample per pixel sits at the pixel centre (stratified, no jitter).
        mi = self.mi
        if self._scalar_mask is None or self._scalar_mask[0] != (width, height):
            sensor = mi.load_dict(
                _perspective(self.camera.fov_deg, width, height, "luminance", 1, jitter=False)
            )
            aov = mi.load_dict({"type": "aov", "aovs": "dd:depth"})
            self._scalar_mask = ((width, height), sensor, aov)
        _, sensor, aov = self._scalar_mask
        p = mi.traverse(sensor)
        p["to_world"] = self.params["sensor.to_world"]
        p.update()
        out = np.array(mi.render(self.scene, sensor=sensor, integrator=aov, spp=1))
        return out[..., -1] > 0  # the depth AOV: the target is the scene's only shape
