"""Time per training step of every weighting strategy relative to EW, on the same batch.

The network is the project's (EfficientNet-B0 features + BiFPN P2-P7, width 64, depth 3) with the
four heads of ``conf/task/`` (pose and box nets on P3-P7, 18 keypoint heatmaps and the segmentation
map on P2), built by ``build_network`` as a run builds it; each head is
trained on a squared error to fixed random targets of its output's shape, so the step has the real
forward/backward graph without a dataset. One step is what the training module does: zero grads,
forward, ``strategy.backward``, clip to norm 1, AdamW step, ``on_after_optimizer_step``; the
warm-up steps are an epoch, ended as the module ends one, and the timed steps come after it.
Strategies are timed in interleaved rounds (each round runs every strategy for ``--steps`` steps)
so that drifting machine load hits them alike, and every timed step is paired with an EW step
just before it; the table gives the median wall time of a step and the median ratio to its paired
EW step, in wall time and in process CPU time (less sensitive to other processes on a shared
machine). Prints a markdown table.

    python bench/weighting.py [--size 256] [--batch 4] [--steps 1] [--rounds 10] [--device cpu]
    python bench/weighting.py --quick        # one round, 64 px, a tiny network: that it runs

The family column is measured: the backward passes one step makes through the last shared layer
(loss-level strategies make one; gradient-level ones one a task, GradNorm one more).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time

import torch
from _quick import parse
from hydra.utils import instantiate
from omegaconf import OmegaConf
from torch import Tensor

from mtlpose.data.dataset import DataInfo
from mtlpose.data.toy import TOY_KEYPOINTS
from mtlpose.model.network import MultiTaskNet, build_network
from mtlpose.paths import ROOT
from mtlpose.training.module import load_tasks
from mtlpose.weighting.base import StepContext

CONF = ROOT / "conf" / "weighting"
# Goals: loss-level strategies 1.05x EW, GradNorm 1.5x; other gradient-level ones (T backward
# passes) have none.
LOSS_LEVEL_GOAL = 1.05
GOALS = {"gradnorm": 1.5}


def build_net(size: int, backbone: str = "efficientnet_b0", width: int = 64) -> MultiTaskNet:
    """The paper's network for PHBS with 18 keypoints, built from the task yamls (as a run builds it)."""
    tasks = load_tasks(["pose", "heatmap", "bbox", "segmentation"])
    for t in tasks:
        t.setup(DataInfo(len(TOY_KEYPOINTS), TOY_KEYPOINTS, (size, size), ("mask",)))
    return build_network(
        tasks, backbone={"name": backbone, "pretrained": False}, neck={"width": width, "depth": 3}
    )


def _leaves(out) -> list[Tensor]:
    return list(out.values()) if isinstance(out, dict) else [out]


class Bench:
    """One strategy on its own copy of the network, stepping on a fixed batch."""

    def __init__(self, name: str, net: MultiTaskNet, image: Tensor, targets: dict, seed: int) -> None:
        cfg = OmegaConf.create({"seed": seed, "weighting": OmegaConf.load(CONF / f"{name}.yaml")})
        self.strategy = instantiate(cfg.weighting)
        self.net = copy.deepcopy(net)
        self.strategy.setup(["P", "H", "B", "S"])
        self.strategy.to(image.device)
        groups = [{"params": list(self.net.parameters()), "weight_decay": 1e-4}]
        own = list(self.strategy.parameters())
        if own:
            groups.append({"params": own, "lr": self.strategy.param_lr or 1e-3, "weight_decay": 0.0})
        self.opt = torch.optim.AdamW(groups, lr=1e-3)
        self.image, self.targets = image, targets
        self.epoch_losses: list[Tensor] = []
        self.ctx = StepContext(
            backward=lambda loss, **kw: loss.backward(**kw),
            shared_params=self.net.shared_params(),
            last_shared_params=self.net.last_shared_params(),
            recompute_losses=self._recompute,
        )

    def losses(self) -> Tensor:
        out = self.net(self.image)
        return torch.stack(
            [
                sum(((p - t) ** 2).mean() for p, t in zip(_leaves(out[k]), self.targets[k], strict=True))
                for k in self.targets
            ]
        )

    def _recompute(self) -> Tensor:
        with torch.no_grad():
            return self.losses()

    def passes(self) -> int:
        """Backward passes one step makes through the last shared layer (each computes its gradient
        once): 1 for a loss-level strategy, T or more for a gradient-level one."""
        count = [0]
        handle = self.net.last_shared_params()[0].register_hook(lambda g: count.__setitem__(0, count[0] + 1))
        try:
            self.step()
        finally:
            handle.remove()
        return count[0]

    def end_epoch(self) -> None:
        """The end of an epoch as the module ends one: the epoch hook with the epoch's mean losses.
        After the warm-up, the timed steps are those of a later epoch (GradNorm's ``epoch_mean``
        L(0) is set at the end of epoch 0, and it weights nothing before)."""
        self.strategy.on_train_epoch_end(self.ctx.epoch, torch.stack(self.epoch_losses).mean(0))
        self.ctx.epoch += 1
        self.epoch_losses = []

    def step(self) -> None:
        self.opt.zero_grad(set_to_none=True)
        losses = self.losses()
        self.epoch_losses.append(losses.detach())
        self.strategy.backward(losses, self.ctx)
        torch.nn.utils.clip_grad_norm_([p for g in self.opt.param_groups for p in g["params"]], 1.0)
        self.opt.step()
        self.strategy.on_after_optimizer_step(losses.detach(), self.ctx)
        self.ctx.step += 1


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256, help="square input size in pixels")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=1, help="timed steps per strategy per round")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--warmup", type=int, default=2, help="untimed steps per strategy: its first epoch")
    ap.add_argument("--backbone", default="efficientnet_b0", help="timm backbone of the network")
    ap.add_argument("--width", type=int, default=64, help="BiFPN width")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--only", nargs="*", help="strategy names (default: every conf/weighting yaml)")
    args = parse(
        ap, argv, size=64, batch=2, rounds=1, warmup=1, backbone="test_efficientnet", width=16, threads=1
    )

    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    names = args.only or sorted(p.stem for p in CONF.glob("*.yaml"))
    names = ["ew"] + [n for n in names if n != "ew"]
    net = build_net(args.size, args.backbone, args.width).to(device).train()
    image = torch.rand(args.batch, 3, args.size, args.size, device=device)
    with torch.no_grad():
        out = net(image)
    targets = {k: [torch.randn_like(t) for t in _leaves(v)] for k, v in out.items()}
    benches = {n: Bench(n, net, image, targets, seed=0) for n in names}
    passes = {}
    for n, b in benches.items():  # warm-up (allocator, cudnn autotune, first-step state)
        for _ in range(args.warmup):
            b.step()
        b.end_epoch()
        passes[n] = b.passes()
    wall: dict[str, list[float]] = {n: [] for n in names}
    cpu: dict[str, list[float]] = {n: [] for n in names}
    ref_wall: dict[str, list[float]] = {n: [] for n in names}
    ref_cpu: dict[str, list[float]] = {n: [] for n in names}

    def timed(b: Bench) -> tuple[float, float]:
        _sync(device)
        t0, c0 = time.perf_counter(), time.process_time()
        b.step()
        _sync(device)
        return time.perf_counter() - t0, time.process_time() - c0

    for _ in range(args.rounds):
        for n, b in benches.items():
            for _ in range(args.steps):
                # Paired with an EW step just before (after an untimed one, which absorbs what the
                # previous strategy left in the allocator), so both see the same machine state.
                benches["ew"].step()
                w, c = timed(benches["ew"])
                ref_wall[n].append(w)
                ref_cpu[n].append(c)
                w, c = timed(b)
                wall[n].append(w)
                cpu[n].append(c)

    med = {n: statistics.median(v) for n, v in wall.items()}
    ratio = {n: statistics.median(a / r for a, r in zip(wall[n], ref_wall[n], strict=True)) for n in names}
    ratio_cpu = {n: statistics.median(a / r for a, r in zip(cpu[n], ref_cpu[n], strict=True)) for n in names}
    dev = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"CPU ({torch.get_num_threads()} threads)"
    )
    print(
        f"Step time per strategy, 4 tasks (P, H, B, S), batch {args.batch} x {args.size}^2, {dev}; "
        f"medians over {args.rounds * args.steps} paired steps.\n"
    )
    print("| strategy | family | passes | step (ms) | x EW | x EW (CPU time) | goal |")
    print("|---|---|---:|---:|---:|---:|---|")
    for n in names:
        # the family as measured: one backward pass through the last shared layer is a loss-level step
        gradient = passes[n] > 1
        family = "gradient" if gradient else "loss"
        goal = None if n == "ew" else GOALS.get(n, None if gradient else LOSS_LEVEL_GOAL)
        mark = "" if goal is None else (f"<= {goal} ok" if ratio[n] <= goal else f"<= {goal} MISSED")
        print(
            f"| {n} | {family} | {passes[n]} | {1000 * med[n]:.1f} | {ratio[n]:.2f} | {ratio_cpu[n]:.2f} "
            f"| {mark} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
