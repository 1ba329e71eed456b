import math

import numpy as np
import pytest
import torch
from torchvision.ops import box_iou

from mtlpose.data.dataset import DataInfo
from mtlpose.data.toy import TOY_KEYPOINTS
from mtlpose.tasks.bbox import ciou_loss, decode_boxes
from mtlpose.training.module import load_tasks


def make_task():
    (t,) = load_tasks(["bbox"])
    t.setup(DataInfo(18, TOY_KEYPOINTS, (64, 64), ("mask",)))
    return t


def test_value_ciou_hand_made():
    a = torch.tensor([[0.0, 0, 10, 10]])
    assert ciou_loss(a, a).item() < 1e-6
    # disjoint equal squares side by side: IoU 0, rho^2 = 100, c^2 = 20^2 + 10^2, same aspect
    b = torch.tensor([[10.0, 0, 20, 10]])
    assert torch.allclose(ciou_loss(a, b), torch.tensor([1 + 100 / 500]), atol=1e-5)


def _former_ciou(pred, target, eps=1e-7):
    """The former hand-written loss: 1 - CIoU clamped to [-1, 1], alpha active where IoU > 0.5."""
    px1, py1, px2, py2 = pred.unbind(-1)
    tx1, ty1, tx2, ty2 = target.unbind(-1)
    pw, ph = (px2 - px1).clamp(min=eps), (py2 - py1).clamp(min=eps)
    tw, th = (tx2 - tx1).clamp(min=eps), (ty2 - ty1).clamp(min=eps)
    iw = (torch.minimum(px2, tx2) - torch.maximum(px1, tx1)).clamp(min=0)
    ih = (torch.minimum(py2, ty2) - torch.maximum(py1, ty1)).clamp(min=0)
    inter = iw * ih
    iou = inter / (pw * ph + tw * th - inter + eps)
    cw = torch.maximum(px2, tx2) - torch.minimum(px1, tx1)
    ch = torch.maximum(py2, ty2) - torch.minimum(py1, ty1)
    c2 = cw**2 + ch**2 + eps
    rho2 = ((px1 + px2 - tx1 - tx2) ** 2 + (py1 + py2 - ty1 - ty2) ** 2) / 4
    v = (4 / math.pi**2) * (torch.atan2(tw, th) - torch.atan2(pw, ph)) ** 2
    with torch.no_grad():
        alpha = torch.where(iou > 0.5, v / (1 - iou + v + eps), torch.zeros_like(v))
    return 1 - (iou - rho2 / c2 - alpha * v).clamp(-1.0, 1.0)


def test_value_ciou_loss_equals_the_former_formula():
    """``ciou_loss`` (now torchvision's CIoU / DIoU losses, gated at IoU 0.5) gives the values and
    gradients of the former hand-written loss, on box pairs above and below the gate."""
    g = torch.Generator().manual_seed(0)
    target = torch.rand(256, 2, generator=g) * 40
    target = torch.cat([target, target + 5 + torch.rand(256, 2, generator=g) * 30], -1)
    size = target[:, 2:] - target[:, :2]
    shift = torch.randn(256, 2, generator=g) * size * torch.linspace(0.02, 0.8, 256)[:, None]
    scale = torch.exp(0.4 * torch.randn(256, 2, generator=g))
    centre = (target[:, :2] + target[:, 2:]) / 2 + shift
    pred = torch.cat([centre - size * scale / 2, centre + size * scale / 2], -1)
    iou = box_iou(pred, target).diagonal()
    assert (iou > 0.5).sum() > 30 and (iou < 0.5).sum() > 30 and (iou == 0).sum() > 5
    results = []
    for f in (ciou_loss, _former_ciou):
        x = pred.clone().requires_grad_(True)
        value = f(x, target)
        value.sum().backward()
        results.append((value.detach(), x.grad))
    for new, old in zip(*results, strict=True):
        torch.testing.assert_close(new, old, rtol=1e-5, atol=1e-6)


def test_value_decode_clips_to_the_image_as_the_former_clamp():
    """Clipping with ``image_size`` (now torchvision's ``clip_boxes_to_image``) clamps x to [0, W]
    and y to [0, H], as the former per-coordinate clamp did."""
    g = torch.Generator().manual_seed(0)
    raw = torch.randn(2, 50, 4, generator=g)
    anchors = torch.rand(50, 2, generator=g) * 80 - 10
    anchors = torch.cat([anchors, anchors + 1 + 40 * torch.rand(50, 2, generator=g)], -1).expand(2, -1, -1)
    box = decode_boxes(raw, anchors)
    W, H = 64, 48
    former = torch.stack(
        [box[..., 0].clamp(0, W), box[..., 1].clamp(0, H), box[..., 2].clamp(0, W), box[..., 3].clamp(0, H)],
        dim=-1,
    )
    clipped = decode_boxes(raw, anchors, (W, H))
    assert not torch.equal(clipped, box)  # some boxes leave the image
    torch.testing.assert_close(clipped, former, rtol=0, atol=0)


def test_value_decode_zero_is_anchor():
    anchors = torch.tensor([[0.0, 0, 10, 20]])
    assert torch.allclose(decode_boxes(torch.zeros(1, 4), anchors), anchors)
    shifted = decode_boxes(torch.tensor([[0.5, 0.0, 0.0, 0.0]]), anchors)
    assert torch.allclose(shifted, torch.tensor([[5.0, 0, 15, 20]]))


def test_value_decode_averages_the_assigned_anchors():
    """B reads no other head: a perfect regression at the assigned anchors decodes to the GT box."""
    task = make_task()
    gt = torch.tensor([[16.0, 16.0, 48.0, 48.0]])
    anchors, state = task._state(torch.zeros(1, task.grid.boxes.shape[0], 4), {"box": gt})
    assert (state == 1).sum() >= 1
    pred = torch.zeros(1, anchors.shape[0], 4)
    box = task.decode(pred, {"box": gt})["box"]  # zero offsets: the mean of the assigned anchors
    pos = anchors[state[0] == 1]
    torch.testing.assert_close(box[0], pos.clamp(0, 64).mean(0))
    assert task.metrics({"box": gt}, {"box": gt})["iou"][0] == pytest.approx(1.0)


def test_value_iou_metric_per_image_and_degenerate_boxes():
    """The metric pairs box i with box i (the IoU matrix's diagonal), in float64 whatever the input
    dtype; a prediction clamped to a zero-area box against a zero-area box scores 0, not NaN."""
    task = make_task()
    pred = torch.tensor([[0.0, 0, 10, 10], [64.0, 64, 64, 64], [0.0, 0, 10, 10]], dtype=torch.float16)
    gt = torch.tensor([[5.0, 0, 15, 10], [64.0, 64, 64, 64], [20.0, 20, 30, 30]])
    iou = task.metrics({"box": pred}, {"box": gt})["iou"]
    assert iou.dtype == "float64" and np.allclose(iou, [50 / 150, 0.0, 0.0])
