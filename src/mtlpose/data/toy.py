"""A small synthetic dataset in ``mtlpose.data.format``, drawn with OpenCV (tests and smoke runs).
Public API: the benchmarks (``bench/``) and the tests write their data with :func:`write_toy_dataset`.

The "spacecraft" is 18 body-frame keypoints (a box with a top panel and three antennas, sized like
Tango). Each image projects them with a random pose through a pinhole camera and fills their
convex hull, so images, keypoints, boxes and masks agree exactly; no renderer is needed.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from kornia.geometry.conversions import axis_angle_to_quaternion

from mtlpose.data import format as fmt
from mtlpose.geometry import Camera, project_body_points

__all__ = ["TOY_KEYPOINTS", "write_toy_dataset"]


def _toy_keypoints() -> np.ndarray:
    body = [(x, y, z) for z in (0.0, 0.30) for x in (-0.37, 0.37) for y in (-0.26, 0.30)]
    panel = [(-0.37, -0.385, 0.32), (-0.37, 0.385, 0.32), (0.37, 0.385, 0.32), (0.37, -0.385, 0.32)]
    tips = [(-0.54, 0.49, 0.25), (0.54, 0.49, 0.26), (0.31, -0.58, 0.25)]
    bases = [(-0.30, 0.30, 0.25), (0.30, 0.30, 0.25), (0.31, -0.30, 0.25)]
    pts = np.array(body + panel + tips + bases, dtype=float)
    return pts - pts.mean(axis=0)


TOY_KEYPOINTS = _toy_keypoints()  # (18, 3) metres, body frame


def _draw(rng: np.random.Generator, cam: Camera, distance_m: tuple[float, float]):
    """One random pose and its picture: ``q`` (4,), ``t`` (3,), keypoints (18, 2) px, the grey image
    and the mask (uint8, 255 on the target's convex hull)."""
    resolution = cam.width
    axis = rng.normal(size=3)
    axis *= rng.uniform(0, np.pi) / np.linalg.norm(axis)
    q = axis_angle_to_quaternion(torch.as_tensor(axis[None], dtype=torch.float64))[0].numpy()
    z = rng.uniform(*distance_m)
    xy = rng.uniform(-0.15, 0.15, size=2) * z
    t = np.array([xy[0], xy[1], z])
    kp = project_body_points(TOY_KEYPOINTS, q, t, cam.K).numpy()
    img = (rng.normal(12, 4, size=(resolution, resolution))).clip(0, 255).astype(np.uint8)
    mask = np.zeros((resolution, resolution), np.uint8)
    hull = cv2.convexHull((kp * 16).round().astype(np.int32))
    cv2.fillConvexPoly(mask, hull, 255, lineType=cv2.LINE_8, shift=4)
    img[mask > 0] = 150
    for i, (u, v) in enumerate(kp):  # keypoints drawn with distinct grey levels (learnable)
        cv2.circle(img, (int(u), int(v)), 1, 60 + 10 * i, -1)
    return q, t, kp, img, mask


def _with_extras(rec: fmt.Record, kp: np.ndarray, mask: np.ndarray, masks: bool) -> fmt.Record:
    """Our label extras on a record: keypoints, their visibility, the box and the mask's key."""
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    rec.keypoints_px = kp.tolist()
    rec.keypoints_visible = ((kp[:, 0] >= 0) & (kp[:, 0] < w) & (kp[:, 1] >= 0) & (kp[:, 1] < h)).tolist()
    rec.bbox_xyxy = [float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)]
    if masks:
        rec.mask = fmt.mask_name(rec.filename)
    return rec


def write_toy_dataset(
    root: str | Path,
    sizes: dict[str, int] | None = None,
    *,
    resolution: int = 128,
    fov_deg: float = 35.0,
    distance_m: tuple[float, float] = (3.0, 8.0),
    masks: bool = True,
    extras: bool = True,
    seed: int = 0,
) -> Path:
    """Write a toy dataset.

    Args:
        root: output folder.
        sizes: records per split (default 16 / 8 / 8 for train / validation / test).
        resolution: square image size in pixels.
        fov_deg: horizontal field of view.
        distance_m: range of the target's depth.
        masks: write masks (``masks/<stem>.png``).
        extras: write our label extras (keypoints, visibility, box, mask key); False gives SPEED+-style
            records (pose only).
        seed: RNG seed.

    Returns:
        ``root``.
    """
    root = Path(root)
    sizes = sizes or {"train": 16, "validation": 8, "test": 8}
    rng = np.random.default_rng(seed)
    cam = Camera(resolution, resolution, fov_deg)
    fmt.write_camera(root, fmt.CameraInfo.from_camera(cam))
    fmt.write_keypoints(root, [f"k{i:02d}" for i in range(len(TOY_KEYPOINTS))], TOY_KEYPOINTS)
    fmt.image_dir(root).mkdir(parents=True, exist_ok=True)
    if masks:
        (root / fmt.MASKS).mkdir(exist_ok=True)
    n = 0
    for split, count in sizes.items():
        records = []
        for _ in range(count):
            q, t, kp, img, mask = _draw(rng, cam, distance_m)
            name = f"img{n:05d}.png"
            n += 1
            cv2.imwrite(str(fmt.image_dir(root) / name), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
            rec = fmt.Record(name, q.tolist(), t.tolist())
            if masks:
                cv2.imwrite(str(root / fmt.mask_name(name)), mask)
            records.append(_with_extras(rec, kp, mask, masks) if extras else rec)
        fmt.write_split(root, split, records)
    return root
