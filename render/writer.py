"""Image and mask files, written atomically, and the contact sheet (labels: :mod:`mtlpose.data.format`).

Every file goes to a temporary name in its folder and is renamed into place, so an interrupted
render never leaves a half-written file under a final name.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from mtlpose.data import format as fmt
from mtlpose.data.format import Record, atomic_write


def write_png(path: Path, image: np.ndarray, compression: int = 1, noisy: bool = False) -> None:
    """Write an (H, W, 3) RGB or (H, W) uint8 array as PNG (level 1: fast, files ~10 % larger).

    Args:
        noisy: the image carries sensor noise everywhere: Huffman coding alone (string matching
            finds little in noise; ~1.4x faster) and no filter (the difference of two noisy
            neighbours spreads wider than either, so SUB makes noise harder to compress: files
            7-20 % smaller than with SUB).
    """
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)  # OpenCV writes BGR (20x faster than [..., ::-1])
    # The SUB filter alone: 3x faster to encode than the adaptive choice, files a few % larger.
    png_filter = cv2.IMWRITE_PNG_FILTER_NONE if noisy else cv2.IMWRITE_PNG_FILTER_SUB
    params = [cv2.IMWRITE_PNG_COMPRESSION, compression, cv2.IMWRITE_PNG_FILTER, png_filter]
    if noisy:
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image), params)
    if not ok:
        raise OSError(f"PNG encoding failed for {path}")
    atomic_write(path, buf.tobytes())


def read_png(path: Path) -> np.ndarray:
    """Read a PNG as (H, W, 3) RGB or (H, W) grey uint8."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise OSError(f"cannot read image {path}")
    return img[..., ::-1] if img.ndim == 3 else img


def downsample_area(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area filter (mean over each output pixel's footprint) of an (H, W, C) linear image."""
    H, W = image.shape[:2]
    if (W, H) == (width, height):
        return image
    # INTER_AREA averages each output pixel's footprint; for an integer factor it is the block mean.
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def _srgb_lut() -> np.ndarray:
    x = (np.arange(65536) + 0.5) / 65535  # centre of the bin that index k = floor(65535 x) covers
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.rint(srgb * 255.0).astype(np.uint8)


_SRGB = _srgb_lut()


def linear_to_srgb8(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) linear radiance -> uint8 sRGB (values above 1 clip, as on a sensor).

    A 16-bit lookup table instead of the power law: 15x faster, and equal to the exact curve except
    where a value lies within 1e-5 of a rounding boundary.
    """
    idx = (np.clip(image, 0.0, 1.0) * 65535.0).astype(np.uint16)
    return _SRGB[idx]


def add_noise(image8: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """Additive Gaussian read noise of ``std`` (on [0, 1] values) on a uint8 image."""
    if std <= 0:
        return image8
    noisy = image8.astype(np.float32) + rng.normal(0.0, std * 255.0, image8.shape).astype(np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def mask_bbox(mask: np.ndarray) -> list[float] | None:
    """Tight box ``[x0, y0, x1, y1]`` of a (H, W) bool mask in continuous pixels: the union of the
    mask's pixel squares, so ``x1 = last column + 1``. None for an empty mask."""
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    if len(cols) == 0:
        return None
    return [float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1)]


def contact_sheet(
    root: Path, records: list[Record], columns: int = 4, tile: int = 256, raw_beside: bool = False
) -> np.ndarray:
    """A grid of images with the mask outline (green), bbox (red) and in-frame keypoints (yellow;
    SPEED-11 subset not distinguished), each tile labelled with its file and range.

    Args:
        raw_beside: put each image as rendered left of its overlay (two tiles per image).

    Returns:
        (rows * tile, columns * tile, 3) uint8 RGB (twice as wide with ``raw_beside``).
    """
    rows = max(1, -(-len(records) // columns))
    per = 2 if raw_beside else 1
    sheet = np.zeros((rows * tile, columns * per * tile, 3), np.uint8)
    for n, rec in enumerate(records):
        img = read_png(fmt.image_dir(root) / rec.filename)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, -1)
        H, W = img.shape[:2]
        s = tile / max(H, W)
        out = cv2.resize(img, (round(W * s), round(H * s)), interpolation=cv2.INTER_AREA).copy()
        raw = out.copy()
        if rec.mask:
            m = read_png(fmt.mask_path(root, rec))
            m = cv2.resize(m, (out.shape[1], out.shape[0]), interpolation=cv2.INTER_NEAREST)
            contours, _ = cv2.findContours(
                (m > 127).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
            )
            cv2.drawContours(out, contours, -1, (0, 200, 0), 1)
        if rec.bbox_xyxy:
            x0, y0, x1, y1 = (round(c * s) for c in rec.bbox_xyxy)
            cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), (230, 40, 40), 1)
        for (u, v), vis in zip(rec.keypoints_px or [], rec.keypoints_visible or [], strict=False):
            if vis:
                cv2.circle(out, (int(u * s), int(v * s)), 2, (255, 230, 0), -1)
        rng_m = float(np.linalg.norm(rec.r_Vo2To_vbs_true))
        cv2.putText(
            out,
            f"{Path(rec.filename).stem} {rng_m:.1f}m",
            (3, 12),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.35,
            (200, 200, 200),
            1,
            cv2.LINE_AA,
        )
        r, c = divmod(n, columns)
        c *= per
        if raw_beside:
            sheet[r * tile : r * tile + raw.shape[0], c * tile : c * tile + raw.shape[1]] = raw
            c += 1
        sheet[r * tile : r * tile + out.shape[0], c * tile : c * tile + out.shape[1]] = out
    return sheet
