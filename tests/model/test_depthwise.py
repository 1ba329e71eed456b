"""The depthwise convolutions' other weight-gradient route: the same gradients as torch's, only faster."""

import pytest
import torch
import torch.nn.functional as F
from timm.layers import Conv2dSame
from torch import nn

from mtlpose.model import depthwise
from mtlpose.model.network import build_network
from tests.helpers.tasks import make_tasks

# (channels, map, kernel, stride, padding, dilation): the slow shapes of the quick network (5x5 on
# 3x3 and 6x6 maps, 3x3 on 1x1 and 2x2 maps), a strided and a dilated one
SHAPES = [
    (48, 3, 5, 1, 2, 1),
    (24, 6, 5, 1, 2, 1),
    (16, 9, 5, 2, 0, 1),
    (8, 1, 3, 1, 1, 1),
    (8, 2, 3, 1, 1, 1),
    (8, 5, 5, 1, 4, 2),
    (8, 7, 5, 2, 1, 1),
]


def _grads(fn, x, w, b):
    x, w, b = (t.detach().clone().requires_grad_(True) for t in (x, w, b))
    y = fn(x, w, b)
    g = torch.randn(y.shape, generator=torch.Generator().manual_seed(1)).to(y.dtype)
    (y * g).sum().backward()
    return y.detach(), x.grad, w.grad, b.grad


@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: "c{}-{}px-k{}-s{}-p{}-d{}".format(*s))
def test_the_gradients_are_the_float64_convolutions(shape, channels_last):
    c, hw, k, s, p, d = shape
    torch.manual_seed(0)
    x = torch.randn(4, c, hw, hw)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    w, b = torch.randn(c, 1, k, k), torch.randn(c)
    assert depthwise._slow_weight_grad(w, depthwise._out_hw(x, w, (s, s), (p, p), (d, d)))

    def stock(x, w, b):
        return F.conv2d(x, w, b, s, p, d, c)

    def ours(x, w, b):
        y = depthwise.depthwise_conv2d(x, w, b, (s, s), (p, p), (d, d))
        assert type(y.grad_fn).__name__ == "_DepthwiseConvBackward"  # the other route was taken
        return y

    truth = _grads(stock, x.double(), w.double(), b.double())
    for got in (_grads(ours, x, w, b), _grads(stock, x, w, b)):
        for a, t in zip(got, truth, strict=True):
            assert a.dtype == torch.float32
            assert (a.double() - t).abs().max() <= 2e-6 * t.abs().max()


def test_the_stock_path_where_the_route_does_not_apply():
    torch.manual_seed(0)
    x, w = torch.randn(2, 8, 3, 3), torch.randn(8, 1, 5, 5, requires_grad=True)
    conv = lambda x: depthwise.depthwise_conv2d(x, w, None, (1, 1), (2, 2), (1, 1))  # noqa: E731
    assert type(conv(x).grad_fn).__name__ == "_DepthwiseConvBackward"
    with torch.no_grad():  # inference
        assert conv(x).grad_fn is None
    with torch.autocast("cpu", dtype=torch.bfloat16):  # mixed precision: torch's own
        y = conv(x)
        assert y.dtype == torch.bfloat16 and type(y.grad_fn).__name__ != "_DepthwiseConvBackward"
    y = depthwise.depthwise_conv2d(x.double(), w.double(), None, (1, 1), (2, 2), (1, 1))
    assert type(y.grad_fn).__name__ != "_DepthwiseConvBackward"  # float64: torch's own
    w3 = torch.randn(8, 1, 3, 3, requires_grad=True)  # oneDNN's own fast kernel: 3x3 on 3x3
    y = depthwise.depthwise_conv2d(x, w3, None, (1, 1), (1, 1), (1, 1))
    assert type(y.grad_fn).__name__ != "_DepthwiseConvBackward"


def test_speed_up_swaps_the_depthwise_modules_only():
    net = nn.Sequential(
        nn.Conv2d(8, 8, 5, padding=2, groups=8),
        nn.Conv2d(8, 16, 1),
        nn.Conv2d(16, 16, 3, padding=1, groups=4),  # grouped, not depthwise
        Conv2dSame(16, 16, 5, stride=2, groups=16, bias=False),
    )
    keys = list(net.state_dict())
    x = torch.randn(2, 8, 12, 12)
    before = net(x)
    assert depthwise.speed_up(net) == 2
    assert [type(m) for m in net] == [
        depthwise.DepthwiseConv2d,
        nn.Conv2d,
        nn.Conv2d,
        depthwise.DepthwiseConv2dSame,
    ]
    assert list(net.state_dict()) == keys
    assert torch.allclose(net(x), before, atol=1e-6)


def test_a_training_step_has_the_stock_networks_gradients():
    """EfficientNet-Lite0 (its 5x5 stages) + BiFPN down to 1x1 maps at 64 px, NHWC, a frozen stage."""
    tasks = make_tasks(64)
    kw = dict(
        backbone={"name": "tf_efficientnet_lite0", "pretrained": False, "freeze": 2},
        neck={"width": 16, "depth": 2},
        channels_last=True,
    )
    torch.manual_seed(0)
    stock = build_network(tasks, **kw, fast_depthwise=False)
    fast = build_network(tasks, **kw)
    fast.load_state_dict(stock.state_dict())
    swapped = [
        m for m in fast.modules() if isinstance(m, (depthwise.DepthwiseConv2d, depthwise.DepthwiseConv2dSame))
    ]
    assert len(swapped) == sum(1 for m in stock.modules() if isinstance(m, nn.Conv2d) and m.groups > 1)
    image = torch.rand(2, 3, 64, 64)
    grads = []
    for net in (stock, fast):
        net.train()
        out = net(image)
        loss = sum(v.float().square().mean() for o in out.values() for v in _tensors(o))
        loss.backward()
        grads.append({n: p.grad for n, p in net.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys()
    scale = max(g.abs().max() for g in grads[0].values())
    for name, g in grads[0].items():
        assert (grads[1][name] - g).abs().max() <= 1e-5 * scale, name
        assert grads[1][name].stride() == g.stride(), name  # the layout a fused optimiser reads


def _tensors(o):
    if torch.is_tensor(o):
        return [o]
    return [t for v in (o.values() if isinstance(o, dict) else o) for t in _tensors(v)]
