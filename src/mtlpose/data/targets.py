"""Label helpers shared by the tasks' target builders: output map sizes and the box of a record
without one (the targets themselves are built by the tasks, ``Task.build_targets``)."""

from __future__ import annotations

import numpy as np

__all__ = ["bbox_from_keypoints", "map_size"]


def map_size(width: int, height: int, stride: int) -> tuple[int, int]:
    """(w, h) of a stride-``stride`` map of a (width, height) input: ceil division, as the backbone does."""
    return -(-width // stride), -(-height // stride)


def bbox_from_keypoints(keypoints_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """Tight (4,) box ``[xmin, ymin, xmax, ymax]`` of the keypoints, clipped to the image (pixels).

    Used when a record has no box (SPEED+): SPNv2 does the same when it has no mask.
    """
    kp = np.asarray(keypoints_px, dtype=np.float64)
    lo = kp.min(axis=0)
    hi = kp.max(axis=0)
    box = np.array([lo[0], lo[1], hi[0], hi[1]])
    return np.clip(box, 0.0, [width, height, width, height]).astype(np.float32)
