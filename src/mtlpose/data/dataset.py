"""SpacecraftDataset: one split of a dataset in ``mtlpose.data.format`` (ours or SPEED+) -> samples.

A sample is a dict of tensors, labels at the network input resolution:

* always: ``image`` (3, H, W) float in [0, 1]; ``q`` (4,) (w, x, y, z) body to camera; ``t`` (3,)
  metres; ``K`` (3, 3) intrinsics at the input resolution; ``keypoints`` (K, 2) input pixels;
  ``visible`` (K,) bool; ``index`` () position in the split;
* on request (the active tasks' ``targets``): ``heatmaps`` (K, H/s, W/s); ``box`` (4,) xyxy input
  pixels; ``mask`` (1, H/s, W/s) binary.

A record without the extras (SPEED+) gets keypoints projected from its pose and a box from those
keypoints; it has no mask, so a ``mask`` request fails when the dataset is opened.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from mtlpose.data import format as fmt
from mtlpose.data import targets as tg
from mtlpose.geometry import project_body_points

__all__ = ["DataInfo", "SpacecraftDataset", "TARGET_KEYS"]

TARGET_KEYS = ("heatmaps", "box", "mask")


@dataclass(frozen=True)
class DataInfo:
    """What the tasks need to know about the data.

    Attributes:
        num_keypoints: K.
        points_body_m: (K, 3) keypoints in the body frame, metres.
        image_size: (W, H) network input size in pixels.
        has_masks: every record of the dataset has a mask.
    """

    num_keypoints: int
    points_body_m: np.ndarray
    image_size: tuple[int, int]
    has_masks: bool

    @property
    def available_targets(self) -> tuple[str, ...]:
        """The targets this dataset can build (a mask only where every record has one)."""
        return tuple(k for k in TARGET_KEYS if k != "mask" or self.has_masks)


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
        targets: requested targets and their builder parameters, e.g.
            ``{"heatmaps": {"stride": 4, "sigma": 2.0}, "box": {}, "mask": {"stride": 4}}``.
        keypoints_path: keypoints file when ``root`` has no ``keypoints.json`` (SPEED+).
        transform: callable on the (3, H, W) image (augmentation); labels are not touched.
        cache: keep decoded, resized images (uint8) in memory after first use.
        limit: use only the first ``limit`` records (None: all).
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        *,
        image_size,
        targets: Mapping[str, Mapping] | None = None,
        keypoints_path: str | Path | None = None,
        transform=None,
        cache: bool = False,
        limit: int | None = None,
    ) -> None:
        self.root = Path(root)
        self.split = split
        self.size = _size(image_size)
        self.targets = {k: dict(v or {}) for k, v in (targets or {}).items()}
        unknown = sorted(set(self.targets) - set(TARGET_KEYS))
        if unknown:
            raise ValueError(f"unknown targets {unknown}; the dataset builds {list(TARGET_KEYS)}")
        self.camera = fmt.read_camera(self.root)
        names, self.points_body = fmt.read_keypoints(self.root, keypoints_path)
        self.keypoint_names = names
        self.records = fmt.read_split(self.root, split, num_keypoints=len(names))
        if limit is not None:
            self.records = self.records[:limit]
        if not self.records:
            raise fmt.DatasetError(f"{self.root / (split + '.json')}: no records")
        self.has_masks = all(fmt.mask_path(self.root, r) is not None for r in self.records)
        if "mask" in self.targets and not self.has_masks:
            raise fmt.DatasetError(
                f"{self.root}: split {split} has records without a mask, but a mask target was requested"
            )
        self.transform = transform
        self.cache = cache
        self._images: dict[int, np.ndarray] = {}
        self._masks: dict[int, np.ndarray] = {}
        w, h = self.size
        self.scale = np.array([w / self.camera.width, h / self.camera.height])
        K = self.camera.K.copy()
        K[0] *= self.scale[0]
        K[1] *= self.scale[1]
        self.K = K

    @property
    def info(self) -> DataInfo:
        return DataInfo(len(self.keypoint_names), self.points_body.copy(), self.size, self.has_masks)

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
        if i in self._masks:
            return self._masks[i]
        path = fmt.mask_path(self.root, self.records[i])
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise fmt.DatasetError(f"{path}: cannot decode mask")
        out = tg.build_mask(m, size)
        if self.cache:
            self._masks[i] = out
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
            kp = project_body_points(self.points_body, q, t, self.K).numpy()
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
            "keypoints": torch.from_numpy(kp).float(),
            "visible": torch.from_numpy(vis),
            "index": torch.tensor(i),
        }
        if "heatmaps" in self.targets:
            p = self.targets["heatmaps"]
            stride = p.get("stride", 4)
            sample["heatmaps"] = torch.from_numpy(
                tg.build_heatmaps(kp, vis, tg.map_size(w, h, stride), stride, p.get("sigma", 2.0))
            )
        if "box" in self.targets:
            if rec.bbox_xyxy is not None:
                box = np.asarray(rec.bbox_xyxy) * np.tile(self.scale, 2)
            else:
                box = tg.bbox_from_keypoints(kp, w, h)
            sample["box"] = torch.tensor(box, dtype=torch.float32)
        if "mask" in self.targets:
            stride = self.targets["mask"].get("stride", 4)
            sample["mask"] = torch.from_numpy(self._mask(i, tg.map_size(w, h, stride)))
        return sample
