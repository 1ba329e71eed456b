import torch

from mtlpose.model.layers import LevelConvs, MapHead, SeparableConv


def n(m):
    return sum(p.numel() for p in m.parameters())


def test_value_separable_conv_params():
    assert n(SeparableConv(64, 32, bias=True)) == 64 * 9 + 64 * 32 + 32
    assert n(SeparableConv(64, 32, bias=False, norm=True)) == 64 * 9 + 64 * 32 + 2 * 32


def test_value_map_head_formula():
    for k in (1, 11, 18):
        assert n(MapHead(64, k)) == 45_760 + 129 * k


def test_level_convs_share_convs_not_norms():
    m = LevelConvs(8, 8, 2, num_levels=3)
    x = torch.rand(1, 8, 4, 4)
    m.train()
    m(x, 0)
    assert m.bns[0][0][0].num_batches_tracked == 1
    assert m.bns[0][1][0].num_batches_tracked == 0
