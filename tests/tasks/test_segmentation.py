import pytest
import torch

from mtlpose.tasks.segmentation import mask_iou, segmentation_loss


def test_value_iou_hand_made():
    p = torch.zeros(2, 1, 4, 4, dtype=torch.bool)
    t = torch.zeros_like(p)
    p[0, 0, :2, :2] = True
    t[0, 0, :2, :4] = True
    assert mask_iou(p, t).tolist() == [0.5, 1.0]


def test_value_losses():
    logits = torch.zeros(1, 1, 2, 2)
    mask = torch.tensor([[[[1.0, 0.0], [0.0, 0.0]]]])
    assert segmentation_loss(logits, mask, "mse").item() == pytest.approx(0.25)
    assert segmentation_loss(logits, mask, "bce").item() == pytest.approx(0.6931, abs=1e-4)
    with pytest.raises(ValueError):
        segmentation_loss(logits, mask, "dice")
