"""A small folder laid out as a SPEED+ download, made from our own renders, as a user's copy looks:

    root/camera.json                       cameraMatrix, distCoeffs (SPEED+'s lens), Nu, Nv
    root/synthetic/images/*.jpg            1-channel JPEGs, non-square
    root/synthetic/train.json, validation.json
    root/lightbox/images, test.json        the same renderer, other photometry (a stand-in domain)
    root/sunlamp/images, test.json
    keypoints: none (SPEED+ ships none); records hold filename, q_vbs2tango_true, r_Vo2To_vbs_true.

The lens is applied to the pinhole renders: each output pixel samples the render where
``cv2.undistortPoints`` says its ray lands, so images and ``cv2.projectPoints`` with the
coefficients agree. The masks (which SPEED+ lacks) are distorted alike and kept beside, as truth.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

SPEEDPLUS_DIST = [-0.223830166, 0.514097971, -0.000664996, -0.000214048, -0.131242274]  # k1 k2 p1 p2 k3
SPLITS = {"synthetic/train": 20, "synthetic/validation": 8, "lightbox/test": 6, "sunlamp/test": 6}


def distortion_maps(K: np.ndarray, dist, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of the distorted image, where to sample the pinhole image (remap's maps)."""
    j, i = np.meshgrid(np.arange(width), np.arange(height))
    centres = np.stack([j + 0.5, i + 0.5], -1).reshape(-1, 1, 2).astype(np.float64)  # continuous px
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    ideal = cv2.undistortPoints(centres, K, np.asarray(dist, float), R=None, P=K, criteria=crit)
    ideal = ideal.reshape(height, width, 2)
    return (ideal[..., 0] - 0.5).astype(np.float32), (ideal[..., 1] - 0.5).astype(
        np.float32
    )  # remap: centres


def _photometry(domain: str, grey: np.ndarray) -> np.ndarray:
    if domain == "lightbox":  # brighter, softer
        return cv2.GaussianBlur(np.clip(grey * 1.3 + 10, 0, 255), (0, 0), 0.8)
    if domain == "sunlamp":  # harsher, darker shadows
        return np.clip(((grey / 255.0) ** 1.6) * 255 * 1.2, 0, 255)
    return grey


def write_speedplus_copy(src: Path, dst: Path, dist=SPEEDPLUS_DIST, splits=SPLITS) -> Path:
    """Lay out the renders of ``src`` (ours, pinhole) as a SPEED+ folder at ``dst``."""
    src, dst = Path(src), Path(dst)
    cam = json.loads((src / "camera.json").read_text())
    K, W, H = np.asarray(cam["cameraMatrix"], float), int(cam["Nu"]), int(cam["Nv"])
    mx, my = distortion_maps(K, dist, W, H)
    records = [
        r for s in ("train", "validation", "test") for r in json.loads((src / f"{s}.json").read_text())
    ]
    if len(records) < sum(splits.values()):
        raise ValueError(f"{src} has {len(records)} images, the layout needs {sum(splits.values())}")
    dst.mkdir(parents=True, exist_ok=True)
    (dst / "camera.json").write_text(
        json.dumps({"Nu": W, "Nv": H, "cameraMatrix": K.tolist(), "distCoeffs": list(dist)}, indent=1)
    )
    it = iter(records)
    for ref, n in splits.items():
        domain, split = ref.split("/")
        (dst / domain / "images").mkdir(parents=True, exist_ok=True)
        (dst / domain / "masks_truth").mkdir(exist_ok=True)
        out = []
        for _ in range(n):
            r = next(it)
            grey = cv2.cvtColor(cv2.imread(str(src / "images" / r["filename"])), cv2.COLOR_BGR2GRAY)
            img = cv2.remap(_photometry(domain, grey.astype(np.float32)), mx, my, cv2.INTER_LINEAR)
            name = Path(r["filename"]).stem + ".jpg"
            cv2.imwrite(
                str(dst / domain / "images" / name),
                img.round().astype(np.uint8),
                [cv2.IMWRITE_JPEG_QUALITY, 95],
            )
            mask = cv2.imread(str(src / r["mask"]), cv2.IMREAD_GRAYSCALE)
            cv2.imwrite(
                str(dst / domain / "masks_truth" / (Path(name).stem + ".png")),
                cv2.remap(mask, mx, my, cv2.INTER_NEAREST),
            )
            out.append({k: r[k] for k in ("q_vbs2tango_true", "r_Vo2To_vbs_true")} | {"filename": name})
        (dst / domain / f"{split}.json").write_text(json.dumps(out, indent=1))
    return dst


def speedplus_keypoints(root):
    """The renders' own 18 keypoints, kept beside the SPEED+ copy (pass as data.keypoints_path)."""
    return root.parent / "keypoints.json"
