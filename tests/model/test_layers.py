import pytest
import torch

from mtlpose.model.layers import LevelConvs, MapHead, P2Head, SeparableConv


def n(m):
    return sum(p.numel() for p in m.parameters())


def test_value_separable_conv_params():
    assert n(SeparableConv(64, 32, bias=True)) == 64 * 9 + 64 * 32 + 32
    assert n(SeparableConv(64, 32, bias=False, norm=True)) == 64 * 9 + 64 * 32 + 2 * 32


def test_value_map_head_formula():
    for k in (1, 11, 18):
        assert n(MapHead(64, k)) == 45_760 + 129 * k


def test_p2_head_is_a_map_head_on_the_finest_level():
    head = P2Head(8, 3, stride=4, strides=[4, 8], what="maps")
    feats = [torch.rand(2, 8, 6, 6), torch.rand(2, 8, 3, 3)]
    with torch.no_grad():
        assert torch.equal(head.eval()(feats), head.head(feats[0]))
    assert head(feats).shape == (2, 3, 6, 6) and n(head) == n(MapHead(8, 3))
    assert all(k.startswith("head.") for k in head.state_dict())  # H's and S's saved weights load by key
    with pytest.raises(ValueError, match="maps at stride 4, but the finest neck level has stride 8"):
        P2Head(8, 3, stride=4, strides=[8, 16], what="maps")


def test_level_convs_share_convs_not_norms():
    m = LevelConvs(8, 8, 2, num_levels=3)
    x = torch.rand(1, 8, 4, 4)
    m.train()
    m(x, 0)
    assert m.bns[0][0][0].num_batches_tracked == 1
    assert m.bns[0][1][0].num_batches_tracked == 0
