"""The depthwise convolutions' weight-gradient route (mtlpose.model.depthwise) against oneDNN's.

    python bench/depthwise.py                # 96 px, batch 8, PHBS, 1 thread (about a minute)
    python bench/depthwise.py --quick        # one round of a small batch: that it runs

Prints, for the quick network's slow shapes, the median time of the weight gradient alone by oneDNN
and by the route the network takes, then the whole training step (forward, the four losses,
backward, clipping, fused AdamW) of the quick profile's network with ``fast_depthwise`` off and on,
the two interleaved round by round so that drift on a shared CPU hits both alike.
"""

from __future__ import annotations

import statistics
import time

import torch
import torch.nn.functional as F
from _batch import ew_step, phbs_batch, quick_network, step_args

from mtlpose.model import depthwise

# (channels, map, kernel, stride, padding) of the quick network at 96 px: EfficientNet-Lite0's 5x5
# stages and the BiFPN's 3x3 convolutions on its two coarsest levels
SHAPES = [
    (1152, 3, 5, 1, 2),
    (672, 6, 5, 1, 2),
    (672, 9, 5, 2, 0),
    (480, 6, 5, 1, 2),
    (32, 2, 3, 1, 1),
    (32, 1, 3, 1, 1),
]


def median_ms(fn, n: int = 40) -> float:
    fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def weight_grad_ms(
    batch: int, c: int, hw: int, k: int, s: int, p: int, repeats: int
) -> tuple[float, float, str]:
    """(oneDNN's ms, the route's ms, the route's name) for one shape."""
    x = torch.randn(batch, c, hw, hw).contiguous(memory_format=torch.channels_last)
    w = torch.randn(c, 1, k, k)
    g = torch.randn_like(F.conv2d(x, w, None, s, p, 1, c))
    geo = (s, s), (p, p), (1, 1)
    small = g.shape[-2] * g.shape[-1] <= depthwise._TINY
    route = depthwise._weight_grad_windows if small else depthwise._weight_grad_conv

    def onednn():
        mask = (False, True, False)
        return torch.ops.aten.convolution_backward(g, x, w, None, *geo, False, (0, 0), c, mask)[1]

    ours = median_ms(lambda: route(x, g, (k, k), *geo), repeats)
    return median_ms(onednn, repeats), ours, route.__name__


def weight_grads(batch: int, repeats: int) -> None:
    print(f"weight gradient of one depthwise convolution, batch {batch}, NHWC (ms)")
    for c, hw, k, s, p in SHAPES:
        ref, ours, name = weight_grad_ms(batch, c, hw, k, s, p, repeats)
        print(f"  {c:5d} ch {hw}x{hw} k{k} s{s}: oneDNN {ref:6.3f}  {name} {ours:6.3f}  {ours / ref:.2f}x")


def steps(size: int, batch: int, rounds: int) -> None:
    tasks, data = phbs_batch(size, batch)

    def variant(fast: bool):
        torch.manual_seed(0)
        net = quick_network(
            tasks, bn_momentum={"neck": 0.1, "heads": 0.1}, channels_last=True, fast_depthwise=fast
        )
        return ew_step(net, tasks, data)

    run = {fast: variant(fast) for fast in (False, True)}
    times = {fast: [] for fast in run}
    for _ in range(rounds):
        for fast, step in run.items():
            times[fast].append(step())
    off, on = (statistics.median(times[f]) for f in (False, True))
    print(f"quick training step, {size} px, batch {batch}, PHBS, {rounds} rounds interleaved")
    print(f"  fast_depthwise=false {off:.4f} s  fast_depthwise=true {on:.4f} s  {on / off:.3f}x")


def _repeats(ap) -> None:
    ap.add_argument("--repeats", type=int, default=40, help="timed calls per weight-gradient median")


def main() -> None:
    args = step_args(__doc__, rounds=12, extra=_repeats, repeats=3)
    weight_grads(args.batch, args.repeats)
    steps(args.size, args.batch, args.rounds)


if __name__ == "__main__":
    main()
