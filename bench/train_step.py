"""Training-step benchmark: the real data loader against the same step on in-memory tensors.

    python bench/train_step.py                       # CPU, 512 px, batch 4, PHBS (a couple of minutes)
    python bench/train_step.py --device cuda --batch 16 --amp --steps 30     # GPU, bf16
    python bench/train_step.py --quick               # one round of one step at 64 px: that it runs

Reports step times (medians over ``--rounds`` alternated blocks of ``--steps`` in-memory and loader
steps, after warm-up), their ratio (goal <= 1.05: the loader keeps up), the share of the step spent
waiting for the loader, and images/s. Data: ``--root`` if given, else a generated dataset at the
input size. Workers default to 0 on a machine with <= 2 cores, where a worker process competes with
torch's threads for the cores. With workers, the alternation lets them refill their queue during the
next in-memory block, so the ratio is then a lower bound; the wait share is exact either way.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch
from _quick import parse
from omegaconf import OmegaConf

from mtlpose.data.datamodule import SpacecraftDataModule
from mtlpose.data.toy import write_toy_dataset
from mtlpose.model.network import build_network
from mtlpose.training.module import load_tasks

DATA_YAML = Path(__file__).resolve().parents[1] / "conf" / "data" / "default.yaml"


def make_tasks():
    return {t.name: t for t in load_tasks(["pose", "heatmap", "bbox", "segmentation"])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=None)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=4, help="timed steps per block")
    ap.add_argument("--rounds", type=int, default=3, help="memory/loader block pairs, alternated")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument(
        "--workers",
        type=int,
        default=None,
        help="loader workers (default: 0 on <= 2 cores, else cores - 2, at most 8)",
    )
    ap.add_argument("--backbone", default="efficientnet_b0")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--amp", action="store_true", help="bf16 autocast (GPU)")
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = parse(ap, size=64, steps=1, rounds=1, warmup=1, backbone="test_efficientnet", threads=1)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.workers is None:
        cores = os.cpu_count() or 1
        args.workers = 0 if cores <= 2 else min(8, cores - 2)
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True

    tmp = None
    root = args.root
    if root is None:
        tmp = tempfile.TemporaryDirectory()
        n = args.batch * (args.steps * args.rounds + 1)
        root = write_toy_dataset(
            Path(tmp.name) / "ds", {"train": n, "validation": 1, "test": 1}, resolution=args.size
        )
    dm = SpacecraftDataModule(
        root=root,
        image_size=args.size,
        batch_size=args.batch,
        num_workers=args.workers,
        pin_memory=device.type == "cuda",
        cache_images=False,
        augment=OmegaConf.to_container(OmegaConf.load(DATA_YAML).augment),  # the training default
    )
    info = dm.info()
    tasks = make_tasks()
    for t in tasks.values():
        t.setup(info)
    dm.set_tasks(list(tasks.values()))
    dm.setup("fit")
    net = build_network(
        list(tasks.values()),
        backbone={"name": args.backbone, "pretrained": False},
        neck={"width": 64, "depth": 3},
    ).to(device)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)

    def step(batch):
        batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.amp):
            out = net(batch["image"])
            loss = sum(t.loss(out[t.name], batch) for t in tasks.values())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize()

    def block(get, waits: list[float] | None = None) -> list[float]:
        times = []
        for _ in range(args.steps):
            t0 = time.perf_counter()
            batch = get()
            if waits is not None:
                waits.append(time.perf_counter() - t0)
            step(batch)
            times.append(time.perf_counter() - t0)
        return times

    loader = dm.train_dataloader()
    it = iter(loader)  # one iterator for the whole run: workers, if any, stay up
    fixed = next(it)
    for _ in range(args.warmup):
        step(fixed)
    # Alternate the two kinds of block so that drift (allocator, caches, clock) hits both alike.
    t_mem_all, t_loader_all, waits = [], [], []
    for _ in range(args.rounds):
        t_mem_all += block(lambda: fixed)
        t_loader_all += block(lambda: next(it), waits)
    t_mem, t_loader = statistics.median(t_mem_all), statistics.median(t_loader_all)
    res = {
        "device": torch.cuda.get_device_name()
        if device.type == "cuda"
        else f"cpu ({torch.get_num_threads()} threads)",
        "size": args.size,
        "batch": args.batch,
        "amp": args.amp,
        "backbone": args.backbone,
        "tasks": "PHBS",
        "workers": args.workers,
        "step_s_loader": round(t_loader, 4),
        "step_s_memory": round(t_mem, 4),
        "ratio_loader_over_memory": round(t_loader / t_mem, 3),
        # the direct measure: time the step waits for the loader (worker contention is not in it)
        "loader_wait_s_median": round(statistics.median(waits), 4),
        "loader_wait_fraction": round(sum(waits) / sum(t_loader_all), 4),
        "steps_timed": len(t_mem_all) + len(t_loader_all),
        "images_per_s_memory": round(args.batch / t_mem, 2),
        "images_per_s_loader": round(args.batch / t_loader, 2),
    }
    print(json.dumps(res, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
