import torch
from torchvision.ops import box_iou

from mtlpose.tasks import anchors as anchors_module
from mtlpose.tasks.anchors import assign_anchors, make_anchors

SCALES = [1.0, 2 ** (1 / 3), 2 ** (2 / 3)]
RATIOS = [(1.0, 1.0), (1.4, 0.7), (0.7, 1.4)]


def test_value_count_512():
    boxes, strides = make_anchors((512, 512), (8, 16, 32, 64, 128), SCALES, RATIOS, 4.0)
    assert boxes.shape == (49_104, 4) and strides.shape == (49_104,)


def test_convention_order_width_height():
    """(level, row, column, anchor) order; x runs over the width for non-square input."""
    boxes, strides = make_anchors((64, 32), (8,), [1.0], [(1.0, 1.0)], 4.0)
    assert boxes.shape[0] == 8 * 4
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2
    assert centres[0].tolist() == [4.0, 4.0]
    assert centres[1].tolist() == [12.0, 4.0]  # next column
    assert centres[8].tolist() == [4.0, 12.0]  # next row
    assert (boxes[0, 2] - boxes[0, 0]).item() == 32.0


def test_value_iou_hand_made():
    a = torch.tensor([[0.0, 0, 10, 10]])
    b = torch.tensor([[5.0, 0, 15, 10], [20.0, 20, 30, 30]])
    assert torch.allclose(box_iou(a, b), torch.tensor([[50 / 150, 0.0]]))


def test_one_box_iou_torchvisions():
    """The anchors module keeps no IoU of its own: assignment and the B metric use torchvision's."""
    assert "box_iou" not in anchors_module.__all__
    assert getattr(anchors_module, "box_iou", box_iou) is box_iou


def test_value_assignment_states():
    anchors = torch.tensor([[0.0, 0, 10, 10], [1.0, 0, 11, 10], [4.0, 0, 14, 10], [50.0, 50, 60, 60]])
    gt = torch.tensor([[0.0, 0, 10, 10]])
    # IoUs: 1, 9/11, 6/14 = 0.43 (ignored), 0
    assert assign_anchors(anchors, gt, 0.5, 0.4, False).tolist() == [[1, 1, -1, 0]]
    tiny = torch.tensor([[52.0, 52, 53, 53]])  # best IoU 0.01: positive only by match_best
    assert assign_anchors(anchors, tiny, 0.5, 0.4, False).tolist() == [[0, 0, 0, 0]]
    assert assign_anchors(anchors, tiny, 0.5, 0.4, True).tolist() == [[0, 0, 0, 1]]
