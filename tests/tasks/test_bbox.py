import numpy as np
import pytest
import torch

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
