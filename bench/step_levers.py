"""What the quick profile's cheaper training step is made of: memory format, frozen stages, fused AdamW.

    python bench/step_levers.py                   # 96 px, batch 8, PHBS, 1 thread (about a minute)
    python bench/step_levers.py --size 128 --threads 2
    python bench/step_levers.py --quick           # one round of a small batch: that it runs

Times one training step (forward, the four task losses, backward, clipping, AdamW) of the quick
profile's network (EfficientNet-Lite0 with ImageNet weights + BiFPN width 32) for every variant of
``channels_last`` x ``freeze`` x ``fused`` (AdamW's one-kernel update of every tensor against
its per-tensor loop), the variants interleaved round by round so that drift on a shared
CPU hits all alike, and prints each variant's median step time and its ratio to the NCHW,
nothing-frozen, per-tensor-AdamW step.
"""

from __future__ import annotations

import itertools
import json
import statistics

from _batch import ew_step, phbs_batch, quick_network, step_args


def main() -> None:
    args = step_args(
        __doc__, rounds=8, extra=lambda ap: ap.add_argument("--freeze", type=int, nargs="+", default=[0, 4])
    )
    tasks, batch = phbs_batch(args.size, args.batch)

    def variant(channels_last: bool, freeze: int, fused: bool):
        net = quick_network(tasks, freeze=freeze, channels_last=channels_last)
        return ew_step(net, tasks, batch, fused=fused)

    names = list(itertools.product((False, True), args.freeze, (False, True)))
    steps = {n: variant(*n) for n in names}
    times = {n: [] for n in names}
    for _ in range(args.rounds):
        for n in names:
            times[n].append(steps[n]())
    ref = statistics.median(times[(False, args.freeze[0], False)])
    rows = []
    for (cl, fr, fu), ts in times.items():
        med = statistics.median(ts)
        rows.append(
            {
                "channels_last": cl,
                "freeze": fr,
                "fused": fu,
                "step_s": round(med, 4),
                "x_ref": round(med / ref, 3),
            }
        )
    print(f"{args.size} px, batch {args.batch}, PHBS, {args.threads} thread(s), {args.rounds} rounds")
    print(f"{'layout':<8} {'freeze':>6} {'AdamW':>9} {'step s':>8} {'x ref':>7}")
    for r in rows:
        layout = "NHWC" if r["channels_last"] else "NCHW"
        adam = "fused" if r["fused"] else "per-tensor"
        print(f"{layout:<8} {r['freeze']:>6} {adam:>9} {r['step_s']:>8.3f} {r['x_ref']:>7.3f}")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
