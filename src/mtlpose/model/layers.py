"""Convolution blocks shared by the neck and the heads (EfficientDet / SPNv2 layer definitions).

A depthwise-separable conv is a 3x3 depthwise conv without bias followed by a 1x1 pointwise conv;
whether the pointwise conv has a bias and whether a norm and an activation follow are options, so
the blocks reproduce SPNv2's parameter counts exactly (see ``docs``/tests for the numbers).
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn

__all__ = ["ConvNorm", "LevelConvs", "MapHead", "P2Head", "SeparableConv", "get_act"]

_ACTS = {"silu": nn.SiLU, "relu": nn.ReLU, "identity": nn.Identity}


def get_act(name: str | None) -> nn.Module:
    """An activation module by name (``silu``, ``relu``, ``identity``/None)."""
    if name is None:
        return nn.Identity()
    try:
        return _ACTS[name]()
    except KeyError:
        raise ValueError(f"unknown activation {name!r}; choose one of {sorted(_ACTS)}") from None


class SeparableConv(nn.Module):
    """3x3 depthwise conv (no bias) + 1x1 pointwise conv [+ BatchNorm] [+ activation].

    Args:
        in_channels: input channels C_in.
        out_channels: output channels C_out.
        bias: bias on the pointwise conv.
        norm: add a BatchNorm2d after the pointwise conv.
        act: activation name after the norm (None: linear output).
        bn_momentum: BatchNorm momentum (PyTorch convention).
        bn_eps: BatchNorm epsilon.

    Shape:
        (B, C_in, H, W) -> (B, C_out, H, W)
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        *,
        bias: bool = True,
        norm: bool = False,
        act: str | None = None,
        bn_momentum: float = 0.01,
        bn_eps: float = 1e-4,
    ) -> None:
        super().__init__()
        self.conv_dw = nn.Conv2d(in_channels, in_channels, 3, padding=1, groups=in_channels, bias=False)
        self.conv_pw = nn.Conv2d(in_channels, out_channels, 1, bias=bias)
        self.bn = nn.BatchNorm2d(out_channels, momentum=bn_momentum, eps=bn_eps) if norm else nn.Identity()
        self.act = get_act(act)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.bn(self.conv_pw(self.conv_dw(x))))


class ConvNorm(nn.Module):
    """1x1 conv (with bias) + BatchNorm, no activation: the BiFPN's channel adapter.

    Shape:
        (B, C_in, H, W) -> (B, C_out, H, W)
    """

    def __init__(
        self, in_channels: int, out_channels: int, *, bn_momentum: float = 0.01, bn_eps: float = 1e-4
    ):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 1)
        self.bn = nn.BatchNorm2d(out_channels, momentum=bn_momentum, eps=bn_eps)

    def forward(self, x: Tensor) -> Tensor:
        return self.bn(self.conv(x))


class LevelConvs(nn.Module):
    """``depth`` separable convs (no bias) shared across pyramid levels, with a BatchNorm per level.

    EfficientDet's head body: the convs see every level, the norms do not (level statistics differ).
    ``num_sets`` gives separate norms per refinement iteration (SPNv2's iterative subnets).

    Args:
        in_channels: channels of the first conv's input.
        width: channels of every conv's output.
        depth: number of conv + BN + SiLU blocks.
        num_levels: pyramid levels served (5 for P3-P7).
        num_sets: independent sets of norms.
        bn_momentum, bn_eps: BatchNorm settings (SPNv2 heads: 0.003, 1e-5).

    Shape:
        (B, in_channels, h, w) -> (B, width, h, w)
    """

    def __init__(
        self,
        in_channels: int,
        width: int,
        depth: int,
        num_levels: int,
        *,
        num_sets: int = 1,
        bn_momentum: float = 0.003,
        bn_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        self.convs = nn.ModuleList(
            [SeparableConv(in_channels if i == 0 else width, width, bias=False) for i in range(depth)]
        )
        self.bns = nn.ModuleList(
            [
                nn.ModuleList(
                    [
                        nn.ModuleList(
                            [nn.BatchNorm2d(width, momentum=bn_momentum, eps=bn_eps) for _ in range(depth)]
                        )
                        for _ in range(num_levels)
                    ]
                )
                for _ in range(num_sets)
            ]
        )
        self.act = nn.SiLU()

    def forward(self, x: Tensor, level: int, set_index: int = 0) -> Tensor:
        for conv, bn in zip(self.convs, self.bns[set_index][level], strict=True):
            x = self.act(bn(conv(x)))
        return x


class MapHead(nn.Module):
    """Dense head on the stride-4 map (SPNv2's heatmap and segmentation heads).

    Three separable convs without bias, each + BN + SiLU (widths C -> 2C -> 2C -> 2C, capped at 256),
    then a linear separable conv with bias to ``out_channels``. Parameter count at C = 64:
    45,760 + 129 * out_channels.

    Shape:
        (B, C, H/4, W/4) -> (B, out_channels, H/4, W/4)
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        *,
        depth: int = 3,
        bn_momentum: float = 0.003,
        bn_eps: float = 1e-4,
    ) -> None:
        super().__init__()
        mid = min(2 * in_channels, 256)
        self.body = nn.Sequential(
            *[
                SeparableConv(
                    in_channels if i == 0 else mid,
                    mid,
                    bias=False,
                    norm=True,
                    act="silu",
                    bn_momentum=bn_momentum,
                    bn_eps=bn_eps,
                )
                for i in range(depth)
            ]
        )
        self.out = SeparableConv(mid, out_channels, bias=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.out(self.body(x))


class P2Head(nn.Module):
    """A :class:`MapHead` on the neck's finest level (stride 4): the head of the dense tasks (H, S).

    Args:
        channels: neck channels C.
        out_channels: output maps.
        stride: the task's map stride in input pixels; must be the finest neck stride.
        strides: the neck's level strides (finest first).
        what: what the maps are, for the error message (``heatmaps``, ``masks``).

    Shape:
        list of 6 maps (B, C, H/s, W/s), s = 4..128 -> (B, out_channels, H/4, W/4).
    """

    def __init__(self, channels: int, out_channels: int, *, stride: int, strides: Sequence[int], what: str):
        super().__init__()
        if strides[0] != stride:
            raise ValueError(f"{what} at stride {stride}, but the finest neck level has stride {strides[0]}")
        self.head = MapHead(channels, out_channels)

    def forward(self, feats: list[Tensor]) -> Tensor:
        return self.head(feats[0])
