"""H: keypoint heatmaps, and pose by PnP on their peaks (SPNv2's heatmap head).

Method: Park & D'Amico, SPNv2 (2023), heatmap head at phi = 0 with K = 18 keypoints (the paper's
count): three separable conv + BN + SiLU blocks on the stride-4 BiFPN level, then a linear separable
conv to K maps (48,082 parameters at width 64). Targets are unnormalised Gaussians (sigma 2 cells);
the loss is the squared error summed over pixels, averaged over keypoints and images.

Deviations from SPNv2, all deliberate:
    * Peaks are decoded with sub-pixel precision (a parabola through the log of the peak and its
      neighbours, exact for a Gaussian) in the continuous-pixel convention shared with the targets,
      so target building and decoding invert each other (SPNv2 floors and takes the hard argmax,
      a bias of half a cell).
    * PnP is EPnP inside RANSAC, then Levenberg-Marquardt on the inliers (SPNv2: plain EPnP).
    * An image with too few confident keypoints is a failure that counts in the metrics (scored in
      :func:`mtlpose.tasks.base.pose_metrics`), never dropped. As in SPNv2's 2023 fix, so is a PnP
      solution behind the camera, beyond ``max_depth_m`` or with its origin outside the image.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mtlpose.data.targets import map_size
from mtlpose.model.layers import P2Head
from mtlpose.tasks.base import Task, pose_metrics, summarize_pose

__all__ = ["HeatmapTask", "build_heatmaps", "decode_heatmaps", "heatmap_loss", "solve_pnp"]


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

    Convention:
        Continuous pixels (``mtlpose.geometry``): a map of stride ``s`` has its cell ``(j, i)``
        centred on input pixel ``((j + 0.5) s, (i + 0.5) s)``. A keypoint at input pixel ``u`` sits
        at map coordinate ``u / s``; the Gaussian is centred there exactly (SPNv2 floors it to a
        cell, which biases decoding by half a cell), so building and :func:`decode_heatmaps`
        invert each other.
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


def heatmap_loss(pred: Tensor, target: Tensor, reduction: str = "sum") -> Tensor:
    """Pixel MSE of heatmaps.

    Args:
        pred, target: (B, K, h, w).
        reduction: ``sum`` over pixels then mean over keypoints and images (SPNv2), or ``mean`` over all.
    """
    err = (pred.float() - target.float()) ** 2
    if reduction == "sum":
        return err.sum(dim=(-2, -1)).mean()
    if reduction == "mean":
        return err.mean()
    raise ValueError(f"heatmap loss reduction must be 'sum' or 'mean', got {reduction!r}")


def decode_heatmaps(maps: Tensor, stride: tuple[float, float]) -> tuple[Tensor, Tensor]:
    """Sub-pixel peaks of heatmaps.

    Args:
        maps: (B, K, h, w) heatmaps.
        stride: (sx, sy) input pixels per cell.

    Returns:
        keypoints (B, K, 2) in input pixels (continuous convention) and peak values (B, K).

    Convention:
        Cell (j, i) is centred on map coordinate (j + 0.5, i + 0.5); the sub-pixel offset is the
        vertex of the parabola through log-values at j - 1, j, j + 1 (0 at a border or a flat peak).
    """
    B, K, h, w = maps.shape
    flat = maps.float().reshape(B, K, -1)
    val, idx = flat.max(dim=-1)
    iy, ix = idx // w, idx % w
    padded = F.pad(maps.float(), (1, 1, 1, 1), value=0.0)
    bi = torch.arange(B, device=maps.device)[:, None].expand(B, K)
    ki = torch.arange(K, device=maps.device)[None, :].expand(B, K)

    def at(dy, dx):
        return padded[bi, ki, iy + 1 + dy, ix + 1 + dx]

    def offset(lo, mid, hi, inside):
        lo, mid, hi = (torch.log(v.clamp(min=1e-6)) for v in (lo, mid, hi))
        den = lo - 2 * mid + hi
        off = torch.where(den < -1e-9, 0.5 * (lo - hi) / den.clamp(max=-1e-9), torch.zeros_like(den))
        return torch.where(inside, off.clamp(-0.5, 0.5), torch.zeros_like(off))

    c = at(0, 0)
    dx = offset(at(0, -1), c, at(0, 1), (ix > 0) & (ix < w - 1))
    dy = offset(at(-1, 0), c, at(1, 0), (iy > 0) & (iy < h - 1))
    u = (ix.float() + 0.5 + dx) * stride[0]
    v = (iy.float() + 0.5 + dy) * stride[1]
    return torch.stack([u, v], dim=-1), val


def solve_pnp(
    points_body: np.ndarray,
    points_px: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray | None = None,
    *,
    ransac_px: float,
    refine: bool = True,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Pose from 2D-3D correspondences: EPnP in RANSAC, then Levenberg-Marquardt on the inliers.

    Args:
        points_body: (N, 3) body-frame points, metres (N >= 4).
        points_px: (N, 2) their pixels as the lens images them (continuous convention).
        K: (3, 3) intrinsics in the same pixels.
        dist: the lens's OpenCV distortion coefficients, or None for a pinhole.
        ransac_px: RANSAC reprojection threshold, pixels.
        refine: run LM refinement on the inliers.

    Returns:
        (R (3, 3), t (3,)) body to camera, or None when no solution in front of the camera exists.
    """
    obj = np.ascontiguousarray(points_body, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
    K = np.asarray(K, dtype=np.float64)
    if len(obj) < 4:
        return None
    try:
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj,
            img,
            K,
            dist,
            flags=cv2.SOLVEPNP_EPNP,
            reprojectionError=ransac_px,
            iterationsCount=100,
            confidence=0.999,
        )
    except cv2.error:
        return None
    if not ok or inliers is None or len(inliers) < 4:
        return None
    if refine:
        sel = inliers.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(obj[sel], img[sel], K, dist, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.ravel()
    if not np.all(np.isfinite(t)) or t[2] <= 0:
        return None
    return R, t


class HeatmapTask(Task):
    """Keypoint heatmaps and heatmap-based pose (H).

    Args:
        stride: heatmap stride in input pixels (4: the neck's P2).
        sigma: target Gaussian sigma in cells (2).
        reduction: loss reduction, ``sum`` (SPNv2) or ``mean``.
        threshold: a keypoint is used if its peak exceeds this (0.5) ...
        threshold_step: ... which drops by this step (0.1) until ``min_keypoints`` pass ...
        min_threshold: ... but not below this; fewer points then is a failure.
        min_keypoints: points needed for PnP (>= 4; 6 gives RANSAC room).
        ransac_px: RANSAC reprojection threshold in input pixels.
        max_depth_m: a solution farther than this is a failure (SPNv2: 50 m).
    """

    code = "H"
    produces_pose = True
    target_keys = ("heatmaps",)

    def __init__(
        self,
        *,
        stride: int,
        sigma: float,
        reduction: str,
        threshold: float,
        threshold_step: float,
        min_threshold: float,
        min_keypoints: int,
        ransac_px: float,
        max_depth_m: float,
    ) -> None:
        super().__init__()
        if min_keypoints < 4:
            raise ValueError(f"PnP needs at least 4 keypoints, min_keypoints={min_keypoints}")
        self.stride, self.sigma, self.reduction = stride, sigma, reduction
        self.threshold, self.threshold_step, self.min_threshold = threshold, threshold_step, min_threshold
        self.min_keypoints, self.ransac_px, self.max_depth_m = min_keypoints, ransac_px, max_depth_m

    def build_targets(self, labels) -> dict[str, np.ndarray]:
        size = map_size(*labels.size, self.stride)
        return {"heatmaps": build_heatmaps(labels.keypoints, labels.visible, size, self.stride, self.sigma)}

    def build_head(self, channels: int, strides: Sequence[int]) -> nn.Module:
        return P2Head(channels, self.info.num_keypoints, stride=self.stride, strides=strides, what="heatmaps")

    def loss(self, pred, batch) -> Tensor:
        return heatmap_loss(pred, batch["heatmaps"], self.reduction)

    def _select(self, conf: np.ndarray) -> np.ndarray | None:
        thr = self.threshold
        while True:
            keep = conf > thr
            if keep.sum() >= self.min_keypoints:
                return keep
            thr = round(thr - self.threshold_step, 6)
            if thr < self.min_threshold - 1e-9:
                return None

    def _plausible(self, t: np.ndarray, K: np.ndarray, W: int, H: int) -> bool:
        """In front of the camera, within ``max_depth_m``, body origin projecting inside the image."""
        if not 0 < t[2] <= self.max_depth_m:
            return False
        u, v = (K @ t)[:2] / t[2]
        return bool(0 <= u <= W and 0 <= v <= H)

    def decode(self, pred, batch) -> dict[str, Tensor]:
        """``keypoints`` (B, K, 2) input px, ``confidence`` (B, K), ``R`` (B, 3, 3), ``t`` (B, 3) m,
        ``ok`` (B,) False where PnP had too few confident keypoints or no solution."""
        h, w = pred.shape[-2:]
        W, H = batch["image"].shape[-1], batch["image"].shape[-2]
        kps, conf = decode_heatmaps(pred.detach(), (W / w, H / h))
        kps_np, conf_np = kps.cpu().double().numpy(), conf.cpu().double().numpy()
        Ks = batch["K"].detach().cpu().double().numpy()
        dists = batch["dist"].detach().cpu().double().numpy() if "dist" in batch else [None] * len(Ks)
        B = pred.shape[0]
        R = np.tile(np.eye(3), (B, 1, 1))
        t = np.zeros((B, 3))
        ok = np.zeros(B, dtype=bool)
        for b in range(B):
            keep = self._select(conf_np[b])
            if keep is None:
                continue
            pts = self.info.points_body_m[keep]
            sol = solve_pnp(pts, kps_np[b][keep], Ks[b], dists[b], ransac_px=self.ransac_px)
            if sol is not None and self._plausible(sol[1], Ks[b], W, H):
                R[b], t[b] = sol
                ok[b] = True
        return {
            "keypoints": kps,
            "confidence": conf,
            "R": torch.from_numpy(R),
            "t": torch.from_numpy(t),
            "ok": torch.from_numpy(ok),
            "maps": pred.detach(),
        }

    def metrics(self, decoded, batch) -> dict[str, np.ndarray]:
        out = pose_metrics(decoded["R"], decoded["t"], decoded["ok"], batch)
        err = (decoded["keypoints"].cpu() - batch["keypoints"].cpu()).norm(dim=-1)
        vis = batch["visible"].cpu()
        out["keypoint_px"] = ((err * vis).sum(-1) / vis.sum(-1).clamp(min=1)).double().numpy()
        return out

    def summarize(self, per_image) -> dict[str, float]:
        out = summarize_pose(per_image)
        out["keypoint_px_median"] = float(np.median(per_image["keypoint_px"]))
        return out

    def panels(self, decoded, batch, i, image):
        gt = batch["heatmaps"][i].max(0).values.cpu().numpy() if "heatmaps" in batch else None
        pr = decoded["maps"][i].float().max(0).values.clamp(0, 1).cpu().numpy()
        return [(f"{self.code}: heatmaps (max over keypoints)", gt, pr)]
