"""LightningDataModule over the splits of a dataset folder: ours, or SPEED+'s domains.

A split is named by its file relative to ``root``, without ``.json``: ``train`` is ``<root>/train.json``
with its images in ``<root>/images/``; ``synthetic/train`` is SPEED+'s ``<root>/synthetic/train.json``
with ``<root>/synthetic/images/`` (and ``camera.json`` there or in ``root``). The test may be one split
(logged ``test/<code>/...``) or several named ones, the domains (``test/<domain>/<code>/...``).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from pathlib import Path

import lightning as L
import numpy as np
from torch.utils.data import DataLoader, default_collate

from mtlpose.data import format as fmt
from mtlpose.data.dataset import DataInfo, SpacecraftDataset
from mtlpose.data.format import DatasetError
from mtlpose.data.transforms import PhotometricAugment
from mtlpose.runs import is_test_split, split_domain, test_split

__all__ = ["Collate", "SpacecraftDataModule", "SplitTooSmallError", "MissingSplitError"]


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


class MissingSplitError(DatasetError):
    """A split the run needs is not on disk (checked before training, every split at once)."""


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
        train: the training split (see the module docstring).
        validation: the validation split, or None to hold out a seeded ``holdout`` share of the
            training split (SPEED+ copies that ship ``train.json`` alone).
        test: the test split, or ``{domain: split}`` to test on several (SPEED+: ``synthetic``,
            ``lightbox``, ``sunlamp``).
        holdout: the share of the training split held out when ``validation`` is None.
        split_seed: seed of that hold-out.
        keypoints_path: keypoints file for datasets without ``keypoints.json`` (SPEED+).
        cache_images: keep decoded, resized images in memory (small datasets, few workers).
        limit: optional ``{train|validation|test: n}`` to use only the first n records of a split
            (of each test domain; the training split's cut comes before a hold-out).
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
        train: str = "train",
        validation: str | None = "validation",
        test: str | Mapping[str, str] = "test",
        holdout: float = 0.2,
        split_seed: int = 0,
        keypoints_path: str | Path | None = None,
        cache_images: bool = False,
        limit: Mapping[str, int] | None = None,
    ) -> None:
        super().__init__()
        self.root = Path(root)
        # split name -> (option that sets it, file relative to root); "test" or "test/<domain>"
        self.splits: dict[str, tuple[str, str | None]] = {
            "train": ("data.train", train),
            "validation": ("data.validation", validation),
        }
        if isinstance(test, str):
            self.splits[test_split()] = ("data.test", test)
        else:
            if not test:
                raise ValueError("data.test: no test domain given")
            self.splits.update({test_split(d): (f"data.test.{d}", ref) for d, ref in test.items()})
        if validation is None and not 0.0 < holdout < 1.0:
            raise ValueError(f"data.holdout={holdout}: the held-out share must lie in (0, 1)")
        self.holdout, self.split_seed = holdout, split_seed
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

    @property
    def test_splits(self) -> list[str]:
        """The test sets, as their metrics are prefixed: ``["test"]`` or ``["test/<domain>", ...]``."""
        return [s for s in self.splits if is_test_split(s)]

    @property
    def test_domains(self) -> list[str]:
        """The named test domains (empty for a single test split)."""
        return [d for s in self.test_splits if (d := split_domain(s))]

    def _where(self, split: str) -> tuple[Path, str, int | None, list[int] | None]:
        """(folder, split file stem, records cut, record indices or None) of a split."""
        ref = self.splits[split][1]
        kind = split.split("/")[0]
        if self.splits["validation"][1] is None and kind in ("train", "validation"):
            train, val = self._holdout
            indices = train if kind == "train" else val[: self.limit.get("validation", len(val))]
            return *self._ref(self.splits["train"][1]), self.limit.get("train"), indices
        return *self._ref(ref), self.limit.get(kind), None

    def _ref(self, ref: str) -> tuple[Path, str]:
        path = Path(ref)
        return self.root / path.parent, path.name

    @functools.cached_property
    def _holdout(self) -> tuple[list[int], list[int]]:
        """(train, validation) record indices of the seeded hold-out of the training split (read once)."""
        folder, name = self._ref(self.splits["train"][1])
        n = len(fmt.read_split(folder, name, check_files=False))
        n = min(n, self.limit.get("train", n))
        perm = np.random.default_rng(self.split_seed).permutation(n)
        k = min(max(1, round(self.holdout * n)), n - 1)
        return sorted(perm[k:].tolist()), sorted(perm[:k].tolist())

    def _dataset(self, split: str) -> SpacecraftDataset:
        if split not in self.datasets:
            transform = PhotometricAugment(**self.augment) if (split == "train" and self.augment) else None
            folder, name, limit, indices = self._where(split)
            self.datasets[split] = SpacecraftDataset(
                folder,
                name,
                image_size=self.image_size,
                tasks=self.tasks,
                keypoints_path=self.keypoints_path,
                transform=transform,
                cache=self.cache_images,
                limit=limit,
                indices=indices,
            )
        return self.datasets[split]

    def check(self) -> None:
        """Every split the run will use is on disk, with its images; else one error naming each
        missing split's file and the option that sets it. Run before training (by :meth:`info`)."""
        missing = []
        seen = set()
        for split, (option, ref) in self.splits.items():
            if ref is None or ref in seen:
                continue
            seen.add(ref)
            folder, name = self._ref(ref)
            path = folder / f"{name}.json"
            if path.is_file():
                fmt.read_split(folder, name)  # names a missing image or a malformed record
                continue
            hint = f"set {option}=<folder>/<split> (relative to data.root={self.root})"
            if split == "validation":
                hint += (
                    ", or data.validation=null to hold out a seeded data.holdout share of the training split"
                )
            elif split_domain(split):
                hint += f", or drop the domain with ~{option}"
            where = (
                f"folder {folder} does not exist" if not folder.is_dir() else f"{folder} has no {name}.json"
            )
            missing.append(f"{split} split {ref!r}: {where}; {hint}")
        if missing:
            raise MissingSplitError("missing split(s):\n  " + "\n  ".join(missing))

    def info(self) -> DataInfo:
        """Keypoints, input size and mask availability, read from the training split (no targets
        built), once every split has been checked (:meth:`check`)."""
        self.check()
        folder, name, limit, indices = self._where("train")
        ds = SpacecraftDataset(
            folder,
            name,
            image_size=self.image_size,
            keypoints_path=self.keypoints_path,
            limit=limit,
            indices=indices,
        )
        return ds.info

    def setup(self, stage: str | None = None) -> None:
        fit = ("train", "validation")
        splits = {"fit": fit, "validate": ("validation",), "test": tuple(self.test_splits)}
        for split in splits.get(stage, (*fit, *self.test_splits)):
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

    def test_loaders(self) -> list[DataLoader]:
        """One loader per test set, in :attr:`test_splits` order (Lightning's dataloader index)."""
        return [self._loader(s, False) for s in self.test_splits]

    def test_dataloader(self) -> DataLoader | list[DataLoader]:
        """The test loader, or one per test domain (:meth:`test_loaders`)."""
        loaders = self.test_loaders()
        return loaders if self.test_domains else loaders[0]
