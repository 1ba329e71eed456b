"""Training targets built from a record's labels, only those the active tasks ask for.

Convention:
    Continuous pixels (``mtlpose.geometry``): a map of stride ``s`` has its cell ``(j, i)`` centred on
    input pixel ``((j + 0.5) s, (i + 0.5) s)``. A keypoint at input pixel ``u`` sits at map coordinate
    ``u / s``; the Gaussian is centred there exactly (SPNv2 floors it to a cell, which biases decoding
    by half a cell), so target building and heatmap decoding invert each other.
"""

from __future__ import annotations

import numpy as np

__all__ = ["bbox_from_keypoints", "build_heatmaps", "build_mask", "map_size"]


def map_size(width: int, height: int, stride: int) -> tuple[int, int]:
    """(w, h) of a stride-``stride`` map of a (width, height) input: ceil division, as the backbone does."""
    return -(-width // stride), -(-height // stride)


def build_heatmaps(
    keypoints_px: np.ndarray, visible: np.ndarray, size: tuple[int, int], stride: float, sigma: float
) -> np.ndarray:
    """Unnormalised Gaussian heatmaps (peak 1 at the keypoint), one per keypoint.

    Args:
        keypoints_px: (K, 2) keypoints (u, v) in input pixels.
        visible: (K,) bool; an invisible or out-of-frame keypoint gets an all-zero map.
        size: (w, h) heatmap size in cells.
        stride: input pixels per heatmap cell.
        sigma: Gaussian standard deviation in heatmap cells (2 in SPNv2 and the paper).

    Returns:
        (K, h, w) float32 maps in [0, 1].
    """
    w, h = size
    kp = np.asarray(keypoints_px, dtype=np.float64) / stride
    vis = (
        np.asarray(visible, dtype=bool) & (kp[:, 0] >= 0) & (kp[:, 0] < w) & (kp[:, 1] >= 0) & (kp[:, 1] < h)
    )
    xs = np.arange(w) + 0.5
    ys = np.arange(h) + 0.5
    gx = np.exp(-((xs[None, :] - kp[:, :1]) ** 2) / (2 * sigma**2))  # (K, w)
    gy = np.exp(-((ys[None, :] - kp[:, 1:]) ** 2) / (2 * sigma**2))  # (K, h)
    maps = gy[:, :, None] * gx[:, None, :]
    maps[~vis] = 0.0
    return maps.astype(np.float32)


def bbox_from_keypoints(keypoints_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """Tight (4,) box ``[xmin, ymin, xmax, ymax]`` of the keypoints, clipped to the image (pixels).

    Used when a record has no box (SPEED+): SPNv2 does the same when it has no mask.
    """
    kp = np.asarray(keypoints_px, dtype=np.float64)
    lo = kp.min(axis=0)
    hi = kp.max(axis=0)
    box = np.array([lo[0], lo[1], hi[0], hi[1]])
    return np.clip(box, 0.0, [width, height, width, height]).astype(np.float32)


def build_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Binary (1, h, w) float32 target from a uint8 mask: area-resized to the map, thresholded at half.

    Args:
        mask: (H, W) uint8, foreground > 127.
        size: (w, h) map size.
    """
    import cv2

    small = cv2.resize(mask, size, interpolation=cv2.INTER_AREA)
    return (small > 127).astype(np.float32)[None]
