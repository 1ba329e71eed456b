"""Convolution blocks shared by the neck and the heads (EfficientDet / SPNv2 layer definitions).

A depthwise-separable conv is a 3x3 depthwise conv without bias followed by a 1x1 pointwise conv;
whether the pointwise conv has a bias and whether a norm and an activation follow are options, so
the blocks reproduce SPNv2's parameter counts exactly (see ``docs``/tests for the numbers).
"""

from __future__ import annotations

from torch import Tensor, nn

__all__ = ["ConvNorm", "SeparableConv", "get_act"]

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

    def __init__(self, in_channels: int, out_channels: int, *, bn_momentum: float = 0.01, bn_eps: float = 1e-4):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 1)
        self.bn = nn.BatchNorm2d(out_channels, momentum=bn_momentum, eps=bn_eps)

    def forward(self, x: Tensor) -> Tensor:
        return self.bn(self.conv(x))
