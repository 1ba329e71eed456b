"""B: bounding-box regression on the P3-P7 anchors (SPNv2's BoxNet, split off its EfficientPose head).

Method: EfficientDet's box net (Tan et al. 2020) as in SPNv2: three separable convs shared across
levels with a BN per level, then a separable conv to 4 values per anchor (18,852 parameters at width
64 with 9 anchors), decoded RetinaNet-style; loss: Complete IoU (Zheng et al. 2020; its aspect
term only where IoU > 0.5) on positive anchors, summed and divided by max(#positives, 1).

Deviations: SPNv2's box net shares its anchor classifier with the pose net; here B has none and
reads no other head (a task is self-contained), so its decoded box averages the boxes of the anchors
assigned to the ground-truth box: an oracle choice of anchors, so B's IoU measures the regression,
not detection. B is auxiliary (no pose, not deployed). Assignment is as in :mod:`mtlpose.tasks.pose`
(``match_best``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
import torch
from torch import Tensor, nn
from torchvision.ops import box_iou, clip_boxes_to_image, complete_box_iou_loss, distance_box_iou_loss

from mtlpose.model.layers import LevelConvs, SeparableConv
from mtlpose.parallel import count_normaliser
from mtlpose.tasks.anchors import AnchoredTask, flatten_anchors

__all__ = ["BBoxTask", "BoxHead", "ciou_loss", "decode_boxes"]

_MAX_LOG_SIZE = math.log(1000.0 / 16)  # clamp of the size deltas before exp (as in detectron2)


class BoxHead(nn.Module):
    """Box net over P3-P7.

    Shape:
        6 maps (B, C, H/s, W/s) (P2 unused) -> (B, N, 4) raw (dx, dy, dw, dh) per anchor.
    """

    def __init__(self, width: int, num_anchors: int, depth: int, num_levels: int = 5):
        super().__init__()
        self.num_anchors = num_anchors
        self.body = LevelConvs(width, width, depth, num_levels)
        self.out = SeparableConv(width, 4 * num_anchors)

    def forward(self, feats: list[Tensor]) -> Tensor:
        outs = [
            flatten_anchors(self.out(self.body(x, level)), self.num_anchors, 4)
            for level, x in enumerate(feats[1:])
        ]
        return torch.cat(outs, 1)


def decode_boxes(raw: Tensor, anchors: Tensor, image_size: tuple[int, int] | None = None) -> Tensor:
    """RetinaNet decoding: centre + (dx, dy) * anchor size, size * exp(dw, dh).

    Args:
        raw: (..., 4) raw outputs; anchors: (..., 4) xyxy; image_size: (W, H) to clip to, or None.

    Returns:
        (..., 4) xyxy boxes, input pixels.
    """
    wa, ha = anchors[..., 2] - anchors[..., 0], anchors[..., 3] - anchors[..., 1]
    xa, ya = anchors[..., 0] + wa / 2, anchors[..., 1] + ha / 2
    cx, cy = xa + raw[..., 0] * wa, ya + raw[..., 1] * ha
    w = wa * torch.exp(raw[..., 2].clamp(max=_MAX_LOG_SIZE))
    h = ha * torch.exp(raw[..., 3].clamp(max=_MAX_LOG_SIZE))
    box = torch.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], dim=-1)
    if image_size is not None:
        W, H = image_size
        box = clip_boxes_to_image(box, (H, W))
    return box


def ciou_loss(pred: Tensor, target: Tensor) -> Tensor:
    """Per-box Complete-IoU loss ``1 - CIoU`` (torchvision's), its aspect-ratio term only where
    IoU > 0.5: below, the Distance-IoU loss.

    The gate is deliberate, SPNv2's (after Zheng et al.'s extended CIoU, alpha = 0 below IoU 0.5):
    while the boxes overlap little, the aspect term would pull on the shape before the position.

    Args:
        pred, target: (N, 4) xyxy boxes of positive size (``decode_boxes`` gives such).

    Returns:
        (N,) losses, 0 for equal boxes.
    """
    with torch.no_grad():
        iou = box_iou(pred, target).diagonal()  # (N, N) for the N positive anchors of a batch
    return torch.where(
        iou > 0.5,
        complete_box_iou_loss(pred, target, reduction="none"),
        distance_box_iou_loss(pred, target, reduction="none"),
    )


class BBoxTask(AnchoredTask):
    """Bounding-box estimation (B).

    Args:
        depth: box-net depth (3).
        **anchor_args: anchor geometry and assignment, see :class:`AnchoredTask` (P's).
    """

    code = "B"
    produces_pose = False  # said here: a sweep's launch reads it from the source (mtlpose.sweep.ui)
    headline = "iou_median"
    higher_is_better = True

    def __init__(self, *, depth: int, **anchor_args) -> None:
        super().__init__(**anchor_args)
        self.depth = depth

    def build_head(self, channels: int, strides: Sequence[int]) -> nn.Module:
        return BoxHead(channels, self.num_anchors, self.depth)

    def _state(self, pred, batch):
        anchors, _ = self.anchors(pred.shape[1], pred.device)
        return anchors, self.assign(anchors, batch["box"])

    def loss(self, pred, batch) -> Tensor:
        anchors, state = self._state(pred, batch)
        idx_b, idx_n = torch.nonzero(state == 1, as_tuple=True)
        boxes = decode_boxes(pred[idx_b, idx_n].float(), anchors[idx_n])
        count = count_normaliser(torch.tensor(idx_b.numel(), device=boxes.device))
        return ciou_loss(boxes, batch["box"].float()[idx_b]).sum() / count

    def decode(self, pred, batch) -> dict[str, Tensor]:
        """``box`` (B, 4) xyxy input pixels: the mean box of the assigned anchors (module docstring)."""
        anchors, state = self._state(pred, batch)
        boxes = decode_boxes(pred.detach().float(), anchors, self.info.image_size)  # (B, N, 4)
        pos = (state == 1).float()
        return {"box": (boxes * pos[..., None]).sum(1) / pos.sum(1, keepdim=True).clamp(min=1)}

    def metrics(self, decoded, batch) -> dict[str, np.ndarray]:
        iou = box_iou(decoded["box"].float(), batch["box"].float().to(decoded["box"].device)).diagonal()
        iou = iou.nan_to_num(0.0)  # two zero-area boxes (a prediction clamped to the border): 0, not 0/0
        return {"iou": iou.cpu().double().numpy()}

    def panels(self, decoded, batch, i, image):
        out = []
        for box, colour in ((batch["box"][i], (0, 255, 0)), (decoded["box"][i], (255, 64, 64))):
            img = image.copy()
            x1, y1, x2, y2 = (int(round(float(v))) for v in box)
            cv2.rectangle(img, (x1, y1), (x2, y2), colour, 1)
            out.append(img)
        return [(f"{self.code}: box", out[0], out[1])]
