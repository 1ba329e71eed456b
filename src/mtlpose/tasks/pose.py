"""P: direct pose regression, EfficientPose's class, rotation and translation subnets as in SPNv2.

Method: Bukschat & Vetter, EfficientPose (2020), as modified by Park & D'Amico, SPNv2 (2023):
anchors on P3-P7 (9 per cell); a class net scores anchors (focal loss); a rotation net regresses a
6D rotation (Zhou et al. 2019, Gram-Schmidt) and a translation net the projected-centre offset and
the depth, each followed by one residual refinement step; the pose loss is the SPEED score
(geodesic angle + normalised translation error) on positive anchors. Inference takes the single
highest-scoring anchor. Parameter count at width 64, depth 3, 9 anchors: 90,116.

Deviations from SPNv2, all deliberate:
    * Anchor assignment uses the ground-truth box (always available) and, with ``match_best``,
      also makes the best anchor positive, so small targets still train the regression.
    * Depth is ``depth_offset_m + depth_scale_m * raw`` (SPNv2: raw metres, i.e. offset 0, scale 1):
      the offset starts the prediction inside the data's range instead of at 0 m.
    * Every mean over positive anchors divides by max(#positives, 1) (SPNv2 can give 0/0).
    * The class net's output bias starts at the RetinaNet prior (p = 0.01).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from kornia.geometry.calibration import undistort_points
from torch import Tensor, nn
from torchvision.ops import sigmoid_focal_loss

from mtlpose.geometry import (
    project_body_points,
    quaternion_to_rotation_matrix,
    rotation_matrix_to_quaternion,
    speed_score,
)
from mtlpose.model.layers import LevelConvs, SeparableConv
from mtlpose.parallel import count_normaliser
from mtlpose.tasks.anchors import AnchoredTask, flatten_anchors
from mtlpose.tasks.base import pose_metrics, summarize_pose

__all__ = [
    "PoseHead",
    "PoseTask",
    "decode_translation",
    "focal_loss",
    "rot6d_to_matrix",
    "speed_loss",
]


class PoseHead(nn.Module):
    """Class, rotation and translation subnets over P3-P7 (convs shared across levels, BN per level).

    Args:
        width: neck channels C.
        num_anchors: anchors per cell A.
        depth: convs per subnet body (3 at phi = 0); the refinement uses ``depth - 1``.
        num_iter: refinement steps (1 at phi = 0).

    Shape:
        list of 6 maps (B, C, H/s, W/s), s = 4..128 (P2 unused) -> dict ``anchor_logits`` (B, N),
        ``rot6d`` (B, N, 6), ``trans`` (B, N, 3) = raw (dx, dy, z), N = anchors over P3-P7.
    """

    def __init__(self, width: int, num_anchors: int, depth: int, num_iter: int, num_levels: int = 5):
        super().__init__()
        A = self.num_anchors = num_anchors
        self.num_iter = num_iter
        self.cls_body = LevelConvs(width, width, depth, num_levels)
        self.cls_out = SeparableConv(width, A)
        nn.init.constant_(self.cls_out.conv_pw.bias, -math.log((1 - 0.01) / 0.01))
        self.rot_body = LevelConvs(width, width, depth, num_levels)
        self.rot_out = SeparableConv(width, 6 * A)
        self.rot_refine = LevelConvs(width + 6 * A, width, depth - 1, num_levels, num_sets=num_iter)
        self.rot_refine_out = SeparableConv(width, 6 * A)
        self.trans_body = LevelConvs(width, width, depth, num_levels)
        self.trans_xy = SeparableConv(width, 2 * A)
        self.trans_z = SeparableConv(width, A)
        self.trans_refine = LevelConvs(width + 3 * A, width, depth - 1, num_levels, num_sets=num_iter)
        self.trans_refine_xy = SeparableConv(width, 2 * A)
        self.trans_refine_z = SeparableConv(width, A)

    def forward(self, feats: list[Tensor]) -> dict[str, Tensor]:
        A = self.num_anchors
        cls, rot, trans = [], [], []
        for level, x in enumerate(feats[1:]):
            cls.append(flatten_anchors(self.cls_out(self.cls_body(x, level)), A, 1)[..., 0])
            with full_precision(x):  # the pose subnets in fp32 under AMP (see full_precision)
                r, t = self._pose_level(x.float(), level)
            rot.append(r)
            trans.append(t)
        return {"anchor_logits": torch.cat(cls, 1), "rot6d": torch.cat(rot, 1), "trans": torch.cat(trans, 1)}

    def _pose_level(self, x: Tensor, level: int) -> tuple[Tensor, Tensor]:
        A = self.num_anchors
        f = self.rot_body(x, level)
        r = self.rot_out(f)
        for it in range(self.num_iter):
            r = r + self.rot_refine_out(self.rot_refine(torch.cat([f, r], 1), level, it))
        f = self.trans_body(x, level)
        xy, z = self.trans_xy(f), self.trans_z(f)
        for it in range(self.num_iter):
            g = self.trans_refine(torch.cat([f, xy, z], 1), level, it)
            xy = xy + self.trans_refine_xy(g)
            z = z + self.trans_refine_z(g)
        return flatten_anchors(r, A, 6), torch.cat([flatten_anchors(xy, A, 2), flatten_anchors(z, A, 1)], -1)


def full_precision(x: Tensor):
    """Autocast off on ``x``'s device. The rotation and translation subnets and the pose decoding run
    in fp32 under mixed precision: the depth is ``offset + scale * raw_z`` around 12 m, and a bf16
    ``raw_z`` (8 bits of mantissa) would quantise it in steps of centimetres."""
    return torch.autocast(x.device.type, enabled=False)


def rot6d_to_matrix(x: Tensor) -> Tensor:
    """6D rotation (Zhou et al.) to a rotation matrix by Gram-Schmidt.

    Args:
        x: (..., 6) two 3-vectors a1, a2.

    Returns:
        (..., 3, 3) with columns r1 = a1/|a1|, r2 = the part of a2 orthogonal to r1, normalised, and
        r3 = r1 x r2.
    """
    a1, a2 = x[..., :3], x[..., 3:]
    r1 = F.normalize(a1, dim=-1, eps=1e-8)
    r2 = F.normalize(a2 - (r1 * a2).sum(-1, keepdim=True) * r1, dim=-1, eps=1e-8)
    r3 = torch.linalg.cross(r1, r2, dim=-1)
    return torch.stack([r1, r2, r3], dim=-1)


def decode_translation(
    raw: Tensor,
    centres: Tensor,
    strides: Tensor,
    K: Tensor,
    depth_offset_m: float,
    depth_scale_m: float,
    dist: Tensor | None = None,
) -> Tensor:
    """EfficientPose translation: projected centre = anchor centre + (dx, dy) * stride, back-projected.

    Args:
        raw: (..., 3) raw (dx, dy, z) outputs.
        centres: (..., 2) anchor centres, input pixels.
        strides: (...) anchor strides, pixels.
        K: (..., 3, 3) intrinsics at the input resolution.
        depth_offset_m, depth_scale_m: z = offset + scale * raw_z, metres.
        dist: (..., n) lens distortion (OpenCV order) or None; the centre is undistorted before it
            is back-projected, so the ray is the lens's.

    Returns:
        (..., 3) translation in the camera frame, metres.
    """
    c = centres + raw[..., :2] * strides[..., None]
    if dist is not None and bool(dist.ne(0).any()):
        c = undistort_points(c[..., None, :], K, dist.to(c.dtype))[..., 0, :]
    z = depth_offset_m + depth_scale_m * raw[..., 2]
    x = (c[..., 0] - K[..., 0, 2]) * z / K[..., 0, 0]
    y = (c[..., 1] - K[..., 1, 2]) * z / K[..., 1, 1]
    return torch.stack([x, y, z], dim=-1)


def speed_loss(R_pred: Tensor, t_pred: Tensor, R_true: Tensor, t_true: Tensor) -> Tensor:
    """Per-sample SPEED score as a loss: :func:`mtlpose.geometry.speed_score` with ``eps`` 1e-6 (the
    rotation's cosine clamped to +-(1 - 1e-6), ``||t_true||`` to 1e-6), so gradients stay finite.

    Shapes: R (..., 3, 3), t (..., 3) -> (...).
    """
    return speed_score(R_pred, t_pred, R_true, t_true, eps=1e-6)["speed"]


def focal_loss(logits: Tensor, state: Tensor, alpha: float = 0.25, gamma: float = 2.0) -> Tensor:
    """Sigmoid focal loss over anchors (Lin et al. 2017), summed and divided by max(#positives, 1).

    Args:
        logits: (B, N) anchor logits.
        state: (B, N) 1 positive, 0 negative, -1 ignored (zero loss).
    """
    target = (state == 1).to(logits.dtype)
    loss = sigmoid_focal_loss(logits, target, alpha, gamma) * (state >= 0)
    return loss.sum() / count_normaliser(target.sum())


class PoseTask(AnchoredTask):
    """Direct pose estimation (P).

    Args:
        depth: subnet depth (3); num_iter: refinement steps (1).
        focal_alpha, focal_gamma: focal loss (0.25, 2).
        depth_offset_m, depth_scale_m: depth parametrisation (see module docstring).
        cls_weight, pose_weight: weights of the focal and SPEED terms inside the task's loss (1, 1).
        **anchor_args: anchor geometry and assignment, see :class:`AnchoredTask`.
    """

    code = "P"
    produces_pose = True

    def __init__(
        self,
        *,
        depth: int,
        num_iter: int,
        focal_alpha: float,
        focal_gamma: float,
        depth_offset_m: float,
        depth_scale_m: float,
        cls_weight: float,
        pose_weight: float,
        **anchor_args,
    ) -> None:
        super().__init__(**anchor_args)
        self.depth, self.num_iter = depth, num_iter
        self.focal_alpha, self.focal_gamma = focal_alpha, focal_gamma
        self.depth_offset_m, self.depth_scale_m = depth_offset_m, depth_scale_m
        self.cls_weight, self.pose_weight = cls_weight, pose_weight

    def build_head(self, channels: int, strides: Sequence[int]) -> nn.Module:
        return PoseHead(channels, self.num_anchors, self.depth, self.num_iter)

    def _anchors(self, pred, batch):
        return self.anchors(pred["anchor_logits"].shape[1], pred["anchor_logits"].device)

    def _pose_at(self, pred, idx_b: Tensor, idx_n: Tensor, batch, boxes: Tensor, strides: Tensor):
        R = rot6d_to_matrix(pred["rot6d"][idx_b, idx_n].float())
        centres = (boxes[idx_n, :2] + boxes[idx_n, 2:]) / 2
        t = decode_translation(
            pred["trans"][idx_b, idx_n].float(),
            centres,
            strides[idx_n],
            batch["K"].float()[idx_b],
            self.depth_offset_m,
            self.depth_scale_m,
            batch["dist"].float()[idx_b] if "dist" in batch else None,
        )
        return R, t

    def loss(self, pred, batch) -> Tensor:
        with full_precision(pred["trans"]):
            return self._loss(pred, batch)

    def _loss(self, pred, batch) -> Tensor:
        boxes, strides = self._anchors(pred, batch)
        # fp32 here: SPNv2 forces the anchor losses and decoding to fp32 under AMP.
        state = self.assign(boxes, batch["box"])
        cls = focal_loss(pred["anchor_logits"].float(), state, self.focal_alpha, self.focal_gamma)
        idx_b, idx_n = torch.nonzero(state == 1, as_tuple=True)
        R, t = self._pose_at(pred, idx_b, idx_n, batch, boxes, strides)
        R_true = quaternion_to_rotation_matrix(batch["q"].float())[idx_b]
        per_anchor = speed_loss(R, t, R_true, batch["t"].float()[idx_b])
        pose = per_anchor.sum() / count_normaliser(torch.tensor(idx_b.numel(), device=per_anchor.device))
        return self.cls_weight * cls + self.pose_weight * pose

    def decode(self, pred, batch) -> dict[str, Tensor]:
        """Pose of the highest-scoring anchor: ``R`` (B, 3, 3), ``t`` (B, 3) m, ``ok`` (B,) all True,
        ``anchor`` (B,) its index, ``score`` (B,) its probability."""
        with full_precision(pred["trans"]):
            return self._decode(pred, batch)

    def _decode(self, pred, batch) -> dict[str, Tensor]:
        boxes, strides = self._anchors(pred, batch)
        logits = pred["anchor_logits"].float()
        best = logits.argmax(dim=1)
        idx_b = torch.arange(logits.shape[0], device=logits.device)
        R, t = self._pose_at(pred, idx_b, best, batch, boxes, strides)
        return {
            "R": R,
            "t": t,
            "ok": torch.ones_like(best, dtype=torch.bool),
            "anchor": best,
            "score": torch.sigmoid(logits[idx_b, best]),
        }

    def metrics(self, decoded, batch) -> dict[str, np.ndarray]:
        return pose_metrics(decoded["R"], decoded["t"], decoded["ok"], batch)

    def summarize(self, per_image) -> dict[str, float]:
        return summarize_pose(per_image)

    def panels(self, decoded, batch, i, image):
        import cv2

        pts = self.info.points_body_m
        K = batch["K"][i].double()
        d = batch["dist"][i].double() if "dist" in batch else None
        gt = project_body_points(pts, batch["q"][i].double(), batch["t"][i].double(), K, d).numpy()
        q_pred = rotation_matrix_to_quaternion(decoded["R"][i].double().contiguous())
        pr = project_body_points(pts, q_pred, decoded["t"][i].double(), K, d).numpy()
        out = []
        for kp, colour in ((gt, (0, 255, 0)), (pr, (255, 64, 64))):
            img = image.copy()
            for u, v in kp:
                if np.isfinite(u) and np.isfinite(v):
                    cv2.circle(img, (int(u), int(v)), 2, colour, -1)
            out.append(img)
        return [(f"{self.code}: pose (keypoints reprojected)", out[0], out[1])]
