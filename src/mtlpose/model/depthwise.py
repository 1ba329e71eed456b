"""Depthwise convolutions whose weight gradient oneDNN computes slowly on a CPU, computed another way.

oneDNN (torch's CPU convolutions) has a fast backward-weights kernel for 3x3 depthwise convolutions
only: a 5x5 one (EfficientNet's later stages) falls back to a generic kernel, and a map of 2x2 or
less (the BiFPN's coarsest levels at 96 px) to a GEMM per channel: at the quick profile's shapes
many times the forward's time (``bench/depthwise.py``; the figures in ``docs/measurements.md``).
The gradient is the same function either way:

    dL/dw[c, i, j] = sum_n sum_o g[n, c, o] * x_pad[n, c, o * stride + (i, j) * dilation]

i.e. a depthwise correlation of the input by the output gradient, which oneDNN's fast *forward*
kernel computes (:func:`_weight_grad_conv`); on a map of at most 2x2 outputs a windowed einsum is
cheaper still (:func:`_weight_grad_windows`). The forward and the input gradient stay torch's own.

:func:`speed_up` swaps the class of a network's depthwise ``nn.Conv2d`` (and timm's ``Conv2dSame``)
modules for subclasses that take this path on CPU float32 training and the stock one otherwise
(GPU, autocast, inference, tracing): parameters and state-dict keys are unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from timm.layers import Conv2dSame
from timm.layers.padding import pad_same
from torch import Tensor, nn

__all__ = ["speed_up", "depthwise_conv2d"]

_TINY = 4  # output positions at or below which the windowed einsum beats oneDNN and the correlation


def _slow_weight_grad(weight: Tensor, out_hw: tuple[int, int]) -> bool:
    """Shapes where oneDNN's depthwise backward-weights leaves its fast kernel (measured on AVX2)."""
    return weight.shape[-1] > 3 or weight.shape[-2] > 3 or out_hw[0] * out_hw[1] <= _TINY


def _weight_grad_conv(x: Tensor, g: Tensor, k: tuple[int, int], stride, padding, dilation) -> Tensor:
    """dL/dw as one depthwise convolution over the N x C (image, channel) maps of x by those of g."""
    n, c = x.shape[:2]
    ho, wo = g.shape[-2:]
    # (1, N*C, H, W) in the input's own memory order: channels-last x is (N, H, W, C) in memory
    xi = x.permute(2, 3, 0, 1).reshape(1, *x.shape[-2:], n * c).permute(0, 3, 1, 2)
    kernel = g.contiguous().view(n * c, 1, ho, wo)
    out = F.conv2d(xi, kernel, None, dilation, padding, stride, n * c)
    return out[..., : k[0], : k[1]].reshape(n, c, *k).sum(0).unsqueeze(1)


def _weight_grad_windows(x: Tensor, g: Tensor, k: tuple[int, int], stride, padding, dilation) -> Tensor:
    """dL/dw as an einsum over a strided view of x's windows (no copy of them)."""
    xp = F.pad(x, (padding[1], padding[1], padding[0], padding[0])) if any(padding) else x
    xh = xp.permute(0, 2, 3, 1)
    sn, sh, sw, sc = xh.stride()
    n, _, _, c = xh.shape
    ho, wo = g.shape[-2:]
    windows = xh.as_strided(
        (n, ho, wo, *k, c), (sn, sh * stride[0], sw * stride[1], sh * dilation[0], sw * dilation[1], sc)
    )
    return torch.einsum("nhwijc,nhwc->cij", windows, g.permute(0, 2, 3, 1)).unsqueeze(1)


class _DepthwiseConv(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, stride, padding, dilation):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        ctx.geometry = stride, padding, dilation
        return F.conv2d(x, weight, bias, stride, padding, dilation, x.shape[1])

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g):
        x, weight = ctx.saved_tensors
        stride, padding, dilation = ctx.geometry
        gx = gw = gb = None
        if ctx.needs_input_grad[0]:
            gx = torch.ops.aten.convolution_backward(
                g, x, weight, None, stride, padding, dilation, False, (0, 0), x.shape[1], (True, False, False)
            )[0]
        if ctx.needs_input_grad[1]:
            small = g.shape[-2] * g.shape[-1] <= _TINY
            grad = _weight_grad_windows if small else _weight_grad_conv
            # in the weight's own strides, as autograd's gradients are (the fused optimisers read them)
            gw = torch.empty_like(weight).copy_(
                grad(x, g, tuple(weight.shape[-2:]), stride, padding, dilation)
            )
        if ctx.has_bias and ctx.needs_input_grad[2]:
            gb = g.sum((0, 2, 3))
        return gx, gw, gb, None, None, None


def _out_hw(x: Tensor, weight: Tensor, stride, padding, dilation) -> tuple[int, int]:
    return tuple(
        (x.shape[2 + d] + 2 * padding[d] - dilation[d] * (weight.shape[2 + d] - 1) - 1) // stride[d] + 1
        for d in range(2)
    )


def depthwise_conv2d(x: Tensor, weight: Tensor, bias: Tensor | None, stride, padding, dilation) -> Tensor:
    """``F.conv2d(x, weight, bias, stride, padding, dilation, groups=channels)``, with the weight
    gradient of :class:`_DepthwiseConv` where oneDNN's is slow (CPU float32 training only)."""
    fast = (
        weight.requires_grad
        and torch.is_grad_enabled()
        and x.device.type == "cpu"
        and x.dtype == torch.float32
        and not torch.is_autocast_enabled("cpu")
        and not torch.jit.is_tracing()
        and not torch.compiler.is_compiling()
        and _slow_weight_grad(weight, _out_hw(x, weight, stride, padding, dilation))
    )
    if fast:
        return _DepthwiseConv.apply(x, weight, bias, stride, padding, dilation)
    return F.conv2d(x, weight, bias, stride, padding, dilation, x.shape[1])


class DepthwiseConv2d(nn.Conv2d):
    """``nn.Conv2d`` with groups = in = out channels, through :func:`depthwise_conv2d`."""

    def _conv_forward(self, input: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        if self.padding_mode != "zeros" or isinstance(self.padding, str):
            return super()._conv_forward(input, weight, bias)
        return depthwise_conv2d(input, weight, bias, self.stride, self.padding, self.dilation)


class DepthwiseConv2dSame(Conv2dSame):
    """timm's TF-"same" padded convolution, depthwise, through :func:`depthwise_conv2d`."""

    def forward(self, x: Tensor) -> Tensor:
        x = pad_same(x, self.weight.shape[-2:], self.stride, self.dilation)
        return depthwise_conv2d(x, self.weight, self.bias, self.stride, (0, 0), self.dilation)


def speed_up(module: nn.Module) -> int:
    """Give every depthwise convolution of ``module`` the faster weight gradient; returns how many."""
    swaps = {nn.Conv2d: DepthwiseConv2d, Conv2dSame: DepthwiseConv2dSame}
    n = 0
    for m in module.modules():
        new = swaps.get(type(m))
        if new is not None and m.groups > 1 and m.groups == m.in_channels == m.out_channels:
            m.__class__ = new
            n += 1
    return n
