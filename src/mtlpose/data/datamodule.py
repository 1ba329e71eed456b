"""LightningDataModule over the three splits of a dataset folder."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import lightning as L
from torch.utils.data import DataLoader, default_collate

from mtlpose.data.dataset import DataInfo, SpacecraftDataset
from mtlpose.data.format import DatasetError
from mtlpose.data.transforms import PhotometricAugment

__all__ = ["Collate", "SpacecraftDataModule", "SplitTooSmallError"]


class Collate:
    """Batches samples: each task's targets by that task's ``collate``, the labels by torch's default.

    A class, not a closure, so loader worker processes can pickle it.
    """

    def __init__(self, tasks: Sequence) -> None:
        self.owner = {key: t for t in tasks for key in t.target_keys}

    def __call__(self, samples: list[dict]) -> dict:
        own = {k: t.collate(k, [s[k] for s in samples]) for k, t in self.owner.items() if k in samples[0]}
        rest = default_collate([{k: v for k, v in s.items() if k not in own} for s in samples])
        return {**rest, **own}


class SplitTooSmallError(DatasetError):
    """The training split holds fewer images than one batch: the loader (``drop_last``) yields none."""


class SpacecraftDataModule(L.LightningDataModule):
    """Train / validation / test loaders; the samples carry the targets of the tasks set by
    :meth:`set_tasks`.

    Args:
        root: dataset folder (``mtlpose.data.format``).
        image_size: network input size, int (square) or (W, H).
        batch_size: training batch size (evaluation uses the same).
        num_workers: loader worker processes (0: in the main process).
        pin_memory: pin host memory (speeds host-to-GPU copies).
        augment: keyword arguments of :class:`PhotometricAugment`, or None for no augmentation.
        keypoints_path: keypoints file for datasets without ``keypoints.json`` (SPEED+).
        cache_images: keep decoded, resized images in memory (small datasets, few workers).
        limit: optional ``{split: n}`` to use only the first n records of a split.
    """

    def __init__(
        self,
        *,
        root: str | Path,
        image_size,
        batch_size: int,
        num_workers: int,
        pin_memory: bool,
        augment: Mapping | None,
        keypoints_path: str | Path | None = None,
        cache_images: bool = False,
        limit: Mapping[str, int] | None = None,
    ) -> None:
        super().__init__()
        self.root = Path(root)
        self.image_size = image_size
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.pin_memory = pin_memory
        self.augment = dict(augment) if augment else None
        self.keypoints_path = keypoints_path
        self.cache_images = cache_images
        self.limit = dict(limit or {})
        self.tasks: list = []
        self.datasets: dict[str, SpacecraftDataset] = {}

    def set_tasks(self, tasks: Sequence) -> None:
        """The tasks (set up with :meth:`info`) whose targets the samples carry; before :meth:`setup`."""
        keys = [k for t in tasks for k in t.target_keys]
        clash = sorted({k for k in keys if keys.count(k) > 1})
        if clash:
            raise ValueError(f"two tasks build the same target key(s) {clash}: rename one task's target")
        self.tasks = list(tasks)
        self.datasets.clear()

    def _dataset(self, split: str) -> SpacecraftDataset:
        if split not in self.datasets:
            transform = PhotometricAugment(**self.augment) if (split == "train" and self.augment) else None
            self.datasets[split] = SpacecraftDataset(
                self.root,
                split,
                image_size=self.image_size,
                tasks=self.tasks,
                keypoints_path=self.keypoints_path,
                transform=transform,
                cache=self.cache_images,
                limit=self.limit.get(split),
            )
        return self.datasets[split]

    def info(self) -> DataInfo:
        """Keypoints, input size and mask availability, read from the training split (no targets built)."""
        ds = SpacecraftDataset(
            self.root,
            "train",
            image_size=self.image_size,
            keypoints_path=self.keypoints_path,
            limit=self.limit.get("train"),
        )
        return ds.info

    def setup(self, stage: str | None = None) -> None:
        splits = {"fit": ("train", "validation"), "validate": ("validation",), "test": ("test",)}
        for split in splits.get(stage, ("train", "validation", "test")):
            self._dataset(split)
        if stage in ("fit", None):
            self._check_train_size()

    def _check_train_size(self) -> None:
        """Fail before training when the training loader would yield no batch (it drops the last,
        incomplete one), instead of Lightning skipping the fit and the run ending as if it had trained."""
        n = len(self.datasets["train"])
        world = getattr(self.trainer, "world_size", 1) if self.trainer is not None else 1
        per_rank = -(-n // world)  # the distributed sampler's share of each process
        if per_rank >= self.batch_size:
            return
        limit = self.limit.get("train")
        cut = f", cut to data.limit.train={limit}" if limit is not None else ""
        share = f", {per_rank} per process on {world} processes" if world > 1 else ""
        more = "raise data.limit.train or render more" if limit is not None else "render more"
        raise SplitTooSmallError(
            f"training split 'train' of {self.root} has {n} images{cut}{share}: fewer than one batch of "
            f"data.batch_size={self.batch_size}, and the training loader drops incomplete batches, so no "
            f"training step would run. Set data.batch_size={max(per_rank, 1)} or smaller, or use more "
            f"training images ({more})."
        )

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        return DataLoader(
            self._dataset(split),
            batch_size=self.batch_size,
            shuffle=shuffle,
            drop_last=shuffle,
            num_workers=self.num_workers,
            pin_memory=self.pin_memory,
            persistent_workers=self.num_workers > 0,
            collate_fn=Collate(self.tasks),
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("validation", False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False)
