"""GradNorm's step against EW's, with and without the one-walk backward (each head walked once).

    python bench/gradnorm_step.py                 # the quick profile's PHBS step, 1 thread
    python bench/gradnorm_step.py --quick         # one round of a small batch: that it runs

Times one training step (forward, losses, the strategy's backward, AdamW) of the quick profile's
network for EW; GradNorm in the two-pass order (T partial passes for the norms, then the full
backward: what a step context without the shared features gets), its partial passes from the
stacked losses (each walks every head: the stack hands the others a zero gradient) or from each
task's own term; and GradNorm walking each head once. The variants run interleaved round by round
so that drift on a shared CPU hits all alike; prints the median step time of each and its ratio
to EW's.
"""

from __future__ import annotations

import json
import statistics
import time

import torch
from _batch import phbs_batch, quick_network, step_args

from mtlpose.weighting.base import StepContext
from mtlpose.weighting.ew import EW
from mtlpose.weighting.gradnorm import GradNorm


def main() -> None:
    args = step_args(__doc__, rounds=10)
    tasks, batch = phbs_batch(args.size, args.batch)

    def variant(name: str):
        net = quick_network(tasks, channels_last=True)
        params = [p for p in net.parameters() if p.requires_grad]
        opt = torch.optim.AdamW(params, lr=1e-3, fused=True)
        strategy = (
            EW() if name == "EW" else GradNorm(alpha=1.5, lr=0.025, initial_loss="first_step", update_every=1)
        )
        strategy.setup("PHBS")

        def step() -> float:
            t0 = time.perf_counter()
            feats = net.features(batch["image"])
            out = net.run_heads(feats)
            terms = [t.loss(out[t.name], batch) for t in tasks]
            losses = torch.stack(terms)
            once = name.endswith("each head once")
            own = once or name.endswith("own terms")
            ctx = StepContext(
                backward=lambda loss, **kw: loss.backward(**kw),
                shared_params=net.shared_params(),
                last_shared_params=net.last_shared_params(),
                params=params,
                features=feats if once else [],
                loss_terms=terms if own else [],
                task_params=[[p for p in net.heads[t.name].parameters() if p.requires_grad] for t in tasks],
            )
            opt.zero_grad(set_to_none=True)
            strategy.backward(losses, ctx)
            opt.step()
            return time.perf_counter() - t0

        step()  # warm-up (and GradNorm's L(0))
        return step

    names = ["EW", "GradNorm, two passes", "GradNorm, two passes, own terms", "GradNorm, each head once"]
    steps = {n: variant(n) for n in names}
    times = {n: [] for n in names}
    for _ in range(args.rounds):
        for n in names:
            times[n].append(steps[n]())
    ref = statistics.median(times["EW"])
    rows = [{"variant": n, "step_s": round(statistics.median(ts), 4)} for n, ts in times.items()]
    print(f"{args.size} px, batch {args.batch}, PHBS, NHWC, freeze 4, {args.threads} thread(s)", end=", ")
    print(f"{args.rounds} rounds")
    for r in rows:
        r["x_ew"] = round(r["step_s"] / ref, 3)
        print(f"{r['variant']:<32} {r['step_s']:>7.3f} s {r['x_ew']:>7.3f} x EW")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
