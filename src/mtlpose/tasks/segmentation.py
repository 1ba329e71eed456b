"""S: binary segmentation of the spacecraft at stride 4 (SPNv2's segmentation head; the paper's D).

Method: SPNv2's heatmap-head architecture with one output channel (45,889 parameters at width 64).
Loss: pixel MSE between the sigmoid of the logits and the binary mask, as the paper states; ``bce``
(SPNv2's choice) is an option.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mtlpose.data.targets import map_size
from mtlpose.model.layers import P2Head
from mtlpose.tasks.base import Task

__all__ = ["SegmentationTask", "build_mask", "mask_iou", "segmentation_loss"]


def build_mask(mask: np.ndarray) -> np.ndarray:
    """Binary (1, h, w) float32 target from a uint8 mask already area-resized to the map: > half."""
    return (np.asarray(mask) > 127).astype(np.float32)[None]


def segmentation_loss(logits: Tensor, mask: Tensor, kind: str = "mse") -> Tensor:
    """Mean pixel loss. logits, mask: (B, 1, h, w); kind ``mse`` (on probabilities) or ``bce``."""
    logits, mask = logits.float(), mask.float()
    if kind == "mse":
        return F.mse_loss(torch.sigmoid(logits), mask)
    if kind == "bce":
        return F.binary_cross_entropy_with_logits(logits, mask)
    raise ValueError(f"segmentation loss must be 'mse' or 'bce', got {kind!r}")


def mask_iou(pred: Tensor, true: Tensor) -> Tensor:
    """Per-image IoU of binary masks (B, 1, h, w) -> (B,); 1 where both are empty."""
    p, t = pred.bool().flatten(1), true.bool().flatten(1)
    inter = (p & t).sum(1).float()
    union = (p | t).sum(1).float()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))


class SegmentationTask(Task):
    """Segmentation (S).

    Args:
        stride: mask stride in input pixels (4).
        loss: ``mse`` (the paper) or ``bce`` (SPNv2).
    """

    code = "S"
    produces_pose = False  # said here: a sweep's launch reads it from the source (mtlpose.sweep.ui)
    labels = ("mask",)
    target_keys = ("mask",)
    headline = "iou_median"
    higher_is_better = True

    def __init__(self, *, stride: int, loss: str) -> None:
        super().__init__()
        self.stride, self.kind = stride, loss

    def build_targets(self, labels) -> dict[str, np.ndarray]:
        return {"mask": build_mask(labels.mask(map_size(*labels.size, self.stride)))}

    def build_head(self, channels: int, strides: Sequence[int]) -> nn.Module:
        return P2Head(channels, 1, stride=self.stride, strides=strides, what="masks")

    def loss(self, pred, batch) -> Tensor:
        return segmentation_loss(pred, batch["mask"], self.kind)

    def decode(self, pred, batch) -> dict[str, Tensor]:
        """``prob`` (B, 1, h, w) foreground probability and ``mask`` (B, 1, h, w) bool (prob > 0.5)."""
        prob = torch.sigmoid(pred.detach().float())
        return {"prob": prob, "mask": prob > 0.5}

    def metrics(self, decoded, batch) -> dict[str, np.ndarray]:
        return {"iou": mask_iou(decoded["mask"], batch["mask"] > 0.5).cpu().double().numpy()}

    def panels(self, decoded, batch, i, image):
        gt = batch["mask"][i, 0].cpu().numpy() if "mask" in batch else None
        return [(f"{self.code}: mask", gt, decoded["prob"][i, 0].cpu().numpy())]
