"""One PHBS training batch of generated images and its four tasks, as the step benchmarks time them."""

from __future__ import annotations

import tempfile
from pathlib import Path

from mtlpose.data.datamodule import SpacecraftDataModule
from mtlpose.data.toy import write_toy_dataset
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
