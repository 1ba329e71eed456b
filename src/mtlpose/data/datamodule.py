"""LightningDataModule over the three splits of a dataset folder."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import lightning as L
from torch.utils.data import DataLoader

from mtlpose.data.dataset import DataInfo, SpacecraftDataset
from mtlpose.data.transforms import PhotometricAugment

__all__ = ["SpacecraftDataModule"]


class SpacecraftDataModule(L.LightningDataModule):
    """Train / validation / test loaders; only the targets set by :meth:`request_targets` are built.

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
        self.targets: dict[str, dict] = {}
        self.datasets: dict[str, SpacecraftDataset] = {}

    def request_targets(self, targets: Mapping[str, Mapping]) -> None:
        """Merge the targets (and builder parameters) a task needs; call before :meth:`setup`."""
        for key, params in targets.items():
            params = dict(params)
            if key in self.targets and params != self.targets[key]:
                raise ValueError(
                    f"tasks ask for target {key!r} with conflicting parameters: "
                    f"{self.targets[key]} vs {params}"
                )
            self.targets[key] = params
        self.datasets.clear()

    def _dataset(self, split: str) -> SpacecraftDataset:
        if split not in self.datasets:
            transform = PhotometricAugment(**self.augment) if (split == "train" and self.augment) else None
            self.datasets[split] = SpacecraftDataset(
                self.root,
                split,
                image_size=self.image_size,
                targets=self.targets,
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

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        return DataLoader(
            self._dataset(split),
            batch_size=self.batch_size,
            shuffle=shuffle,
            drop_last=shuffle,
            num_workers=self.num_workers,
            pin_memory=self.pin_memory,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("validation", False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False)
