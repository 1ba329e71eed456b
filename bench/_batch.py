"""One PHBS training batch of generated images and its four tasks, and the quick network's EW training
step, as the step benchmarks time them."""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from _quick import parse

from mtlpose.data.datamodule import SpacecraftDataModule
from mtlpose.data.toy import write_toy_dataset
from mtlpose.model.network import build_network
from mtlpose.training.module import load_tasks


def phbs_batch(size: int, batch: int):
    """(tasks, batch): the four tasks set up on a generated dataset and one batch at ``size`` px."""
    tasks = load_tasks(["pose", "heatmap", "bbox", "segmentation"])
    with tempfile.TemporaryDirectory() as tmp:
        root = write_toy_dataset(
            Path(tmp) / "ds", {"train": batch, "validation": 1, "test": 1}, resolution=128
        )
        dm = SpacecraftDataModule(
            root=root, image_size=size, batch_size=batch, num_workers=0, pin_memory=False, augment=None
        )
        info = dm.info()
        for t in tasks:
            t.setup(info)
        dm.set_tasks(tasks)
        dm.setup("fit")
        return tasks, next(iter(dm.train_dataloader()))


def quick_network(tasks, *, freeze: int = 4, **kw):
    """The quick profile's network: EfficientNet-Lite0 with ImageNet weights + BiFPN width 32."""
    backbone = {"name": "tf_efficientnet_lite0", "pretrained": "lite0", "freeze": freeze}
    return build_network(tasks, backbone=backbone, neck={"width": 32, "depth": 3}, **kw)


def ew_step(net, tasks, batch, *, fused: bool = True) -> Callable[[], float]:
    """A timed EW training step (forward, the task losses, backward, clipping, AdamW), warmed up once."""
    opt = torch.optim.AdamW([p for p in net.parameters() if p.requires_grad], lr=1e-3, fused=fused)

    def step() -> float:
        t0 = time.perf_counter()
        out = net(batch["image"])
        loss = sum(t.loss(out[t.name], batch) for t in tasks)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        return time.perf_counter() - t0

    step()
    return step


def step_args(doc: str, rounds: int, extra=None, **quick) -> argparse.Namespace:
    """The step benchmarks' options (input size, batch, threads, rounds; ``extra(parser)`` adds a
    script's own), parsed, with torch's thread count set. ``--quick``: one round of a small batch at
    64 px, and ``quick``'s values of the script's own options."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=rounds)
    if extra is not None:
        extra(ap)
    args = parse(ap, size=64, batch=2, rounds=1, **quick)
    torch.set_num_threads(args.threads)
    return args
