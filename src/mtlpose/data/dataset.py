"""SpacecraftDataset: one split of a dataset in ``mtlpose.data.format`` (ours or SPEED+) -> samples.

A sample is a dict of tensors, labels at the network input resolution:

* always (the labels): ``image`` (3, H, W) float in [0, 1]; ``q`` (4,) (w, x, y, z) body to camera;
  ``t`` (3,) metres; ``K`` (3, 3) intrinsics at the input resolution; ``dist`` (n >= 5,) the lens's
  OpenCV distortion coefficients (zeros for a pinhole; they hold at any scale); ``keypoints`` (K, 2)
  input pixels, where the lens images them; ``visible`` (K,) bool; ``box`` (4,) xyxy input pixels;
  ``index`` () position in the split;
* the active tasks' targets: each task builds its own from the image's :class:`Labels`
  (``Task.build_targets``), e.g. H its heatmaps and S its mask map. The dataset knows no task.

A record without the extras (SPEED+) gets keypoints projected from its pose through the lens
(``camera.json``'s ``distCoeffs``) and a box from those keypoints; it has no mask, so a task that
needs the ``mask`` label fails when the dataset is opened. Images may be grayscale (SPEED+'s 1-channel
JPEGs: replicated to 3 channels) and of any aspect: each axis is scaled to the input size on its own,
and ``K`` with it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from mtlpose.data import format as fmt
from mtlpose.data import targets as tg
from mtlpose.geometry import project_body_points

__all__ = ["DataInfo", "Labels", "SpacecraftDataset", "OPTIONAL_LABELS"]

OPTIONAL_LABELS = ("mask",)  # labels some datasets lack; a task lists those it needs in ``Task.labels``


@dataclass(frozen=True)
class DataInfo:
    """What the tasks need to know about the data.

    Attributes:
        num_keypoints: K.
        points_body_m: (K, 3) keypoints in the body frame, metres.
        image_size: (W, H) network input size in pixels.
        labels: the optional labels every record has (of :data:`OPTIONAL_LABELS`).
    """

    num_keypoints: int
    points_body_m: np.ndarray
    image_size: tuple[int, int]
    labels: tuple[str, ...]


@dataclass(frozen=True)
class Labels:
    """One image's labels at the input resolution, what a task builds its targets from.

    Attributes:
        keypoints: (K, 2) input pixels; visible: (K,) bool (in the frame and not occluded).
        box: (4,) xyxy input pixels.
        size: (W, H) input size.
        mask: ``mask((w, h))`` -> the binary mask area-resized to (w, h), uint8 (H, W); only for a
            dataset with the ``mask`` label.
    """

    keypoints: np.ndarray
    visible: np.ndarray
    box: np.ndarray
    size: tuple[int, int]
    mask: Callable[[tuple[int, int]], np.ndarray] | None = None


def _size(image_size) -> tuple[int, int]:
    if isinstance(image_size, int):
        return image_size, image_size
    w, h = image_size
    return int(w), int(h)


class SpacecraftDataset(Dataset):
    """One split, resized to the network input.

    Args:
        root: dataset folder (``camera.json`` there or one level up).
        split: ``train``, ``validation`` or ``test``.
        image_size: input size, an int (square) or (W, H). Labels are rescaled per axis with it.
        tasks: the active tasks; each adds its targets to every sample (``build_targets``) and
            lists the optional labels it needs (``labels``).
        keypoints_path: keypoints file when ``root`` has no ``keypoints.json`` (SPEED+).
        transform: callable on the (3, H, W) image (augmentation); labels are not touched.
        cache: keep decoded, resized images (uint8) in memory after first use.
        limit: use only the first ``limit`` records (None: all).
        indices: use only these records (after ``limit``), e.g. a held-out part of a split.
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        *,
        image_size,
        tasks: Sequence = (),
        keypoints_path: str | Path | None = None,
        transform=None,
        cache: bool = False,
        limit: int | None = None,
        indices: Sequence[int] | None = None,
    ) -> None:
        self.root = Path(root)
        self.split = split
        self.size = _size(image_size)
        self.tasks = list(tasks)
        self.camera = fmt.read_camera(self.root)
        names, self.points_body = fmt.read_keypoints(self.root, keypoints_path)
        self.keypoint_names = names
        self.records = fmt.read_split(self.root, split, num_keypoints=len(names))
        if limit is not None:
            self.records = self.records[:limit]
        if indices is not None:
            self.records = [self.records[i] for i in indices]
        if not self.records:
            raise fmt.DatasetError(f"{self.root / (split + '.json')}: no records")
        has_masks = all(fmt.mask_path(self.root, r) is not None for r in self.records)
        self.labels = ("mask",) if has_masks else ()
        for t in self.tasks:
            lacking = sorted(set(t.labels) - set(self.labels))
            if lacking:
                raise fmt.DatasetError(
                    f"{self.root}: split {split} has records without the label(s) {', '.join(lacking)} "
                    f"that task {t.code} needs"
                )
        self.transform = transform
        self.cache = cache
        self._images: dict[int, np.ndarray] = {}
        self._masks: dict[tuple[int, tuple[int, int]], np.ndarray] = {}
        w, h = self.size
        self.scale = np.array([w / self.camera.width, h / self.camera.height])
        K = self.camera.K.copy()
        K[0] *= self.scale[0]
        K[1] *= self.scale[1]
        self.K = K
        dist = np.zeros(max(5, self.camera.dist.size))
        dist[: self.camera.dist.size] = self.camera.dist
        self.dist = dist

    @property
    def info(self) -> DataInfo:
        return DataInfo(len(self.keypoint_names), self.points_body.copy(), self.size, self.labels)

    def __len__(self) -> int:
        return len(self.records)

    def _image(self, i: int) -> np.ndarray:
        if i in self._images:
            return self._images[i]
        path = fmt.image_dir(self.root) / self.records[i].filename
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise fmt.DatasetError(f"{path}: cannot decode image")
        if (img.shape[1], img.shape[0]) != (self.camera.width, self.camera.height):
            raise fmt.DatasetError(
                f"{path}: size {img.shape[1]}x{img.shape[0]} differs from camera.json "
                f"{self.camera.width}x{self.camera.height}"
            )
        img = cv2.cvtColor(cv2.resize(img, self.size, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
        if self.cache:
            self._images[i] = img
        return img

    def _mask(self, i: int, size: tuple[int, int]) -> np.ndarray:
        """Record ``i``'s mask area-resized to ``size`` (w, h), uint8 (foreground > 127)."""
        if (i, size) in self._masks:
            return self._masks[i, size]
        path = fmt.mask_path(self.root, self.records[i])
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise fmt.DatasetError(f"{path}: cannot decode mask")
        out = cv2.resize(m, tuple(size), interpolation=cv2.INTER_AREA)
        if self.cache:
            self._masks[i, size] = out
        return out

    def keypoints(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) keypoints in input pixels and (K,) visibility of record ``i``."""
        rec = self.records[i]
        w, h = self.size
        if rec.keypoints_px is not None:
            kp = np.asarray(rec.keypoints_px) * self.scale
            vis = np.asarray(rec.keypoints_visible, dtype=bool)
        else:
            q = np.asarray(rec.q_vbs2tango_true)
            t = np.asarray(rec.r_Vo2To_vbs_true)
            kp = project_body_points(self.points_body, q, t, self.K, self.dist).numpy()
            vis = np.ones(len(kp), dtype=bool)
        vis = vis & (kp[:, 0] >= 0) & (kp[:, 0] < w) & (kp[:, 1] >= 0) & (kp[:, 1] < h)
        return kp, vis

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        rec = self.records[i]
        w, h = self.size
        image = torch.from_numpy(self._image(i)).permute(2, 0, 1).float().div_(255.0)
        if self.transform is not None:
            image = self.transform(image)
        kp, vis = self.keypoints(i)
        sample = {
            "image": image,
            "q": torch.tensor(rec.q_vbs2tango_true, dtype=torch.float32),
            "t": torch.tensor(rec.r_Vo2To_vbs_true, dtype=torch.float32),
            "K": torch.from_numpy(self.K).float(),
            "dist": torch.from_numpy(self.dist).float(),
            "keypoints": torch.from_numpy(kp).float(),
            "visible": torch.from_numpy(vis),
            "index": torch.tensor(i),
        }
        if rec.bbox_xyxy is not None:
            box = np.asarray(rec.bbox_xyxy) * np.tile(self.scale, 2)
        else:
            box = tg.bbox_from_keypoints(kp, w, h)
        sample["box"] = torch.tensor(box, dtype=torch.float32)
        if self.tasks:
            labels = Labels(kp, vis, box, (w, h), (lambda size: self._mask(i, size)) if self.labels else None)
            for t in self.tasks:
                sample.update({k: torch.as_tensor(v) for k, v in t.build_targets(labels).items()})
        return sample
