import numpy as np
import torch

from mtlpose.data.dataset import DataInfo
from mtlpose.data.toy import TOY_KEYPOINTS
from mtlpose.tasks.bbox import ciou_loss, decode_boxes
from mtlpose.training.module import load_tasks


def make_task():
    (t,) = load_tasks(["bbox"])
    t.setup(DataInfo(18, TOY_KEYPOINTS, (64, 64), True))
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


def test_value_decode_uses_anchor_logits_when_present():
    task = make_task()
    n = task.grid.boxes.shape[0]
    pred = torch.zeros(1, n, 4)
    batch = {"box": torch.tensor([[16.0, 16.0, 48.0, 48.0]])}
    logits = torch.zeros(1, n)
    logits[0, 40] = 1.0
    box = task.decode(pred, batch, {"pose": {"anchor_logits": logits}})["box"]
    assert torch.allclose(box, task.grid.boxes[40:41].clamp(0, 64))
    oracle = task.decode(pred, batch)["box"]  # no classifier: anchors assigned to the GT box
    assert task.metrics({"box": oracle}, batch)["iou"][0] > 0.5


def test_value_iou_metric_per_image_and_degenerate_boxes():
    """The metric pairs box i with box i (the IoU matrix's diagonal), in float64 whatever the input
    dtype; a prediction clamped to a zero-area box against a zero-area box scores 0, not NaN."""
    task = make_task()
    pred = torch.tensor([[0.0, 0, 10, 10], [64.0, 64, 64, 64], [0.0, 0, 10, 10]], dtype=torch.float16)
    gt = torch.tensor([[5.0, 0, 15, 10], [64.0, 64, 64, 64], [20.0, 20, 30, 30]])
    iou = task.metrics({"box": pred}, {"box": gt})["iou"]
    assert iou.dtype == "float64" and np.allclose(iou, [50 / 150, 0.0, 0.0])
