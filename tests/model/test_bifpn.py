import pytest
import torch

from mtlpose.model.bifpn import BiFPN


def test_value_param_count_spnv2_phi0():
    assert sum(p.numel() for p in BiFPN([24, 40, 112, 320], 64, 3).parameters()) == 229_960


@pytest.mark.parametrize("hw", [(64, 64), (48, 80)])
def test_shape_levels(hw):
    h, w = hw
    feats = [
        torch.rand(2, c, -(-h // s), -(-w // s)) for c, s in zip((8, 16, 24, 32), (4, 8, 16, 32), strict=True)
    ]
    out = BiFPN([8, 16, 24, 32], 16, 2)(feats)
    assert len(out) == 6
    for o, s in zip(out, (4, 8, 16, 32, 64, 128), strict=True):
        assert o.shape[:2] == (2, 16)
        assert o.shape[-2:] == (max(1, -(-h // s)), max(1, -(-w // s)))


def test_last_shared_params_are_final_layer_outputs():
    fpn = BiFPN([8, 16, 24, 32], 16, 2)
    last = {id(p) for p in fpn.last_shared_params()}
    final = {id(p) for p in fpn.layers[-1].parameters()}
    first = {id(p) for p in fpn.layers[0].parameters()}
    assert last and last <= final and not last & first
    # six output convs of width 16: depthwise 9*16 + pointwise 16*16+16 + BN 2*16 each
    assert sum(p.numel() for p in fpn.last_shared_params()) == 6 * (144 + 272 + 32)
