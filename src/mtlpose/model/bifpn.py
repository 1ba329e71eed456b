"""BiFPN neck over P2-P7 (SPNv2's variant of EfficientDet's, with fast normalised fusion).

At width 64 and depth 3 on ``efficientnet_b0`` it has 229,960 parameters; with the backbone that is
3,825,348 (the paper's Table 2 gives 3,824,772, 576 less; its rows also do not add up to its stated
total, so the SPNv2 layer definition is taken as the reference).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mtlpose.model.layers import ConvNorm, SeparableConv

__all__ = ["BiFPN", "BiFPNLayer"]

NUM_LEVELS = 6  # P2 ... P7


def _resize_to(x: Tensor, ref: Tensor) -> Tensor:
    """Nearest upsampling to ``ref``'s size (exactly x2 for power-of-two inputs, robust otherwise)."""
    return F.interpolate(x, size=ref.shape[-2:], mode="nearest")


def _pool_to(x: Tensor, ref: Tensor) -> Tensor:
    """Max-pool 3x3 stride 2 (EfficientDet's downsampling), then match ``ref``'s size if odd sizes differ."""
    y = F.max_pool2d(x, 3, 2, 1)
    return y if y.shape[-2:] == ref.shape[-2:] else F.interpolate(y, size=ref.shape[-2:], mode="nearest")


class _Fusion(nn.Module):
    """Fast normalised fusion ``sum_i relu(w_i) x_i / (sum_i relu(w_i) + eps)``, then SiLU and a conv."""

    def __init__(self, n: int, width: int, eps: float):
        super().__init__()
        self.w = nn.Parameter(torch.ones(n))
        self.eps = eps
        self.conv = SeparableConv(width, width, bias=True, norm=True, act=None)

    def forward(self, xs: list[Tensor]) -> Tensor:
        w = F.relu(self.w)
        w = w / (w.sum() + self.eps)
        return self.conv(F.silu(sum(wi * xi for wi, xi in zip(w, xs, strict=True))))


class BiFPNLayer(nn.Module):
    """One top-down + bottom-up pass over six levels P2-P7.

    The first layer adapts the four backbone maps (strides 4-32) to ``width`` with 1x1 conv + BN
    (separate adapters for the lateral and the bottom-up inputs of P3-P5, as in EfficientDet) and
    makes P6 = maxpool(conv1x1(C5)), P7 = maxpool(P6).

    Shape:
        first layer: 4 maps (B, C_i, H/s, W/s), s = 4..32; later layers: 6 maps (B, W, H/s, W/s),
        s = 4..128 -> 6 maps (B, width, H/s, W/s).
    """

    def __init__(self, width: int, in_channels: list[int] | None = None, eps: float = 1e-4):
        super().__init__()
        self.first = in_channels is not None
        if self.first:
            c2, c3, c4, c5 = in_channels
            self.lateral = nn.ModuleList([ConvNorm(c, width) for c in (c2, c3, c4, c5)])
            self.lateral_bu = nn.ModuleList([ConvNorm(c, width) for c in (c3, c4, c5)])  # P3-P5 bottom-up
            self.p6 = ConvNorm(c5, width)
        # top-down fuses levels 4..0 (P6..P2) with the level above; bottom-up fuses levels 1..5.
        self.up = nn.ModuleList([_Fusion(2, width, eps) for _ in range(NUM_LEVELS - 1)])
        self.down = nn.ModuleList(
            [_Fusion(3 if i < NUM_LEVELS - 1 else 2, width, eps) for i in range(1, NUM_LEVELS)]
        )

    def output_convs(self) -> list[nn.Module]:
        """The convs producing this layer's six outputs (P2 from top-down, P3-P7 from bottom-up)."""
        return [self.up[0].conv, *[f.conv for f in self.down]]

    def forward(self, feats: list[Tensor]) -> list[Tensor]:
        if self.first:
            c2, c3, c4, c5 = feats
            p6 = F.max_pool2d(self.p6(c5), 3, 2, 1)
            p7 = F.max_pool2d(p6, 3, 2, 1)
            inputs = [m(c) for m, c in zip(self.lateral, (c2, c3, c4, c5), strict=True)] + [p6, p7]
            bu_inputs = [None, *(m(c) for m, c in zip(self.lateral_bu, (c3, c4, c5), strict=True)), p6, p7]
        else:
            inputs = list(feats)
            bu_inputs = inputs
        td = [None] * NUM_LEVELS
        td[-1] = inputs[-1]
        for i in range(NUM_LEVELS - 2, -1, -1):
            td[i] = self.up[i]([inputs[i], _resize_to(td[i + 1], inputs[i])])
        out = [td[0]]
        for i in range(1, NUM_LEVELS):
            prev = _pool_to(out[i - 1], inputs[i])
            xs = [bu_inputs[i], td[i], prev] if i < NUM_LEVELS - 1 else [bu_inputs[i], prev]
            out.append(self.down[i - 1](xs))
        return out


class BiFPN(nn.Module):
    """Stack of ``depth`` BiFPN layers of width ``width`` over P2-P7.

    Args:
        in_channels: channels of the four backbone maps (strides 4, 8, 16, 32).
        width: channels of every output level (64 at SPNv2's phi = 0).
        depth: number of layers (3 at phi = 0).

    Shape:
        4 maps (B, C_i, H/s, W/s) -> 6 maps (B, width, H/s, W/s), s = 4, 8, 16, 32, 64, 128.
    """

    strides = (4, 8, 16, 32, 64, 128)

    def __init__(self, in_channels: list[int], width: int, depth: int):
        super().__init__()
        if depth < 1:
            raise ValueError(f"BiFPN depth must be >= 1, got {depth}")
        self.width = width
        self.layers = nn.ModuleList(
            [BiFPNLayer(width, list(in_channels) if i == 0 else None) for i in range(depth)]
        )

    def last_shared_params(self) -> list[nn.Parameter]:
        """Parameters of the final layer's six output convs: the last layer every task shares."""
        return [p for m in self.layers[-1].output_convs() for p in m.parameters()]

    def forward(self, feats: list[Tensor]) -> list[Tensor]:
        for layer in self.layers:
            feats = layer(feats)
        return feats
