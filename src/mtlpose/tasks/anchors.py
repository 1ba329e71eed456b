"""Anchor boxes on P3-P7 and their assignment to the ground-truth box (shared by P and B).

Convention:
    Image size is (W, H) explicitly (SPNv2 unpacks it as (H, W), which transposes the grid for
    non-square input). Anchors are ordered (level, row, column, anchor), the order in which the
    heads flatten their (B, A * c, h, w) outputs after a permute to (B, h, w, A, c).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor
from torchvision.ops import box_iou

from mtlpose.tasks.base import Task

__all__ = ["AnchorGrid", "AnchoredTask", "assign_anchors", "flatten_anchors", "make_anchors"]


def make_anchors(
    image_size: tuple[int, int],
    strides: Sequence[int],
    scales: Sequence[float],
    ratios: Sequence[tuple[float, float]],
    anchor_scale: float,
) -> tuple[Tensor, Tensor]:
    """EfficientDet anchors.

    Args:
        image_size: (W, H) input pixels.
        strides: level strides (8, 16, 32, 64, 128 for P3-P7); a level has ceil(W/s) x ceil(H/s) cells.
        scales: size multipliers (2^0, 2^(1/3), 2^(2/3)).
        ratios: (x, y) aspect multipliers ((1, 1), (1.4, 0.7), (0.7, 1.4)).
        anchor_scale: base size in strides (4).

    Returns:
        anchors (N, 4) xyxy input pixels and their strides (N,), N = sum_l cells_l * A.
    """
    W, H = image_size
    boxes, strides_out = [], []
    for s in strides:
        w_cells, h_cells = math.ceil(W / s), math.ceil(H / s)
        ys, xs = torch.meshgrid(
            (torch.arange(h_cells, dtype=torch.float64) + 0.5) * s,
            (torch.arange(w_cells, dtype=torch.float64) + 0.5) * s,
            indexing="ij",
        )
        half = torch.tensor(
            [
                [anchor_scale * s * sc * rx / 2, anchor_scale * s * sc * ry / 2]
                for sc in scales
                for rx, ry in ratios
            ],
            dtype=torch.float64,
        )  # (A, 2)
        c = torch.stack([xs, ys], dim=-1).reshape(-1, 1, 2)  # (cells, 1, 2)
        lvl = torch.cat([c - half, c + half], dim=-1).reshape(-1, 4)
        boxes.append(lvl)
        strides_out.append(torch.full((lvl.shape[0],), float(s), dtype=torch.float64))
    return torch.cat(boxes).float(), torch.cat(strides_out).float()


def flatten_anchors(x: Tensor, num_anchors: int, c: int) -> Tensor:
    """A head's level output (B, A * c, h, w) -> (B, h * w * A, c), in the grid's anchor order."""
    b, _, h, w = x.shape
    return x.permute(0, 2, 3, 1).reshape(b, h * w * num_anchors, c)


def assign_anchors(
    anchors: Tensor, gt_boxes: Tensor, pos_iou: float, neg_iou: float, match_best: bool
) -> Tensor:
    """Anchor states for one object per image.

    Args:
        anchors: (N, 4) xyxy.
        gt_boxes: (B, 4) xyxy, one box per image.
        pos_iou: IoU above which an anchor is positive (0.5).
        neg_iou: IoU below which an anchor is negative (0.4); in between it is ignored.
        match_best: also make each image's best-overlapping anchor positive, so a small target
            (no anchor above ``pos_iou``) still trains the regression (RetinaNet's low-quality match;
            SPNv2 leaves such images without positives).

    Returns:
        (B, N) int8 state: 1 positive, 0 negative, -1 ignored.
    """
    iou = box_iou(gt_boxes, anchors)  # (B, N); anchors have positive areas, so no 0/0
    state = torch.full_like(iou, -1, dtype=torch.int8)
    state[iou < neg_iou] = 0
    state[iou >= pos_iou] = 1
    if match_best:
        best = iou.argmax(dim=1)
        state[torch.arange(iou.shape[0], device=iou.device), best] = 1
    return state


class AnchorGrid:
    """Anchors of one input size, cached per device.

    Args:
        image_size: (W, H); strides, scales, ratios, anchor_scale: see :func:`make_anchors`.
    """

    def __init__(self, image_size, strides, scales, ratios, anchor_scale):
        self.boxes, self.strides = make_anchors(image_size, strides, scales, ratios, anchor_scale)
        self.num_per_cell = len(scales) * len(ratios)
        self._on: dict[torch.device, tuple[Tensor, Tensor]] = {}

    def on(self, device: torch.device) -> tuple[Tensor, Tensor]:
        """(boxes (N, 4), strides (N,)) on ``device``."""
        if device not in self._on:
            self._on[device] = (self.boxes.to(device), self.strides.to(device))
        return self._on[device]

    def check(self, n: int) -> None:
        if n != self.boxes.shape[0]:
            raise ValueError(
                f"head output has {n} anchors, the grid {self.boxes.shape[0]}: the network input "
                "size differs from the size the task was set up with"
            )


class AnchoredTask(Task):
    """A task that regresses per anchor on P3-P7 (P and B): anchor geometry, assignment, the grid.

    Args:
        num_anchors: anchors per cell; must equal len(anchor_scales) * len(anchor_ratios) (9).
        anchor_scale, anchor_scales, anchor_ratios: see :func:`make_anchors` (4; 2^0, 2^(1/3),
            2^(2/3); 1:1, 1.4:0.7, 0.7:1.4).
        pos_iou, neg_iou, match_best: see :func:`assign_anchors`.

    These come from ``conf/task/anchors/``, which the yaml of every anchored task names in its
    defaults list, so all such tasks share one grid.
    """

    anchor_strides = (8, 16, 32, 64, 128)

    def __init__(
        self,
        *,
        num_anchors: int,
        anchor_scale: float,
        anchor_scales: Sequence[float],
        anchor_ratios: Sequence[Sequence[float]],
        pos_iou: float,
        neg_iou: float,
        match_best: bool,
    ) -> None:
        super().__init__()
        if num_anchors != len(anchor_scales) * len(anchor_ratios):
            raise ValueError(
                f"num_anchors={num_anchors} but {len(anchor_scales)} scales x {len(anchor_ratios)} ratios"
            )
        self.num_anchors = num_anchors
        self.anchor_args = (list(anchor_scales), [tuple(r) for r in anchor_ratios], anchor_scale)
        self.pos_iou, self.neg_iou, self.match_best = pos_iou, neg_iou, match_best
        self.grid: AnchorGrid | None = None

    def setup(self, info) -> None:
        super().setup(info)
        scales, ratios, anchor_scale = self.anchor_args
        self.grid = AnchorGrid(info.image_size, self.anchor_strides, scales, ratios, anchor_scale)

    def anchors(self, n: int, device: torch.device) -> tuple[Tensor, Tensor]:
        """(boxes (N, 4), strides (N,)) for a head output with ``n`` anchors (checked against the grid)."""
        self.grid.check(n)
        return self.grid.on(device)

    def assign(self, boxes: Tensor, gt_boxes: Tensor) -> Tensor:
        """(B, N) anchor states for the ground-truth boxes (B, 4), see :func:`assign_anchors`."""
        return assign_anchors(boxes, gt_boxes.float(), self.pos_iou, self.neg_iou, self.match_best)
