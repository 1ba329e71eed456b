"""The Task interface: one task = one head + its targets, loss, decoder and metrics.

A task is one file here plus one ``conf/task/<name>.yaml``. The data layer, the network, the
training module, the sweep and the report only iterate over task objects (and the tags a run
records from them); nothing outside a task's file names a task.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from mtlpose.data.dataset import DataInfo, Labels
from mtlpose.geometry import quaternion_to_rotation_matrix, speed_score, thresholded_speed
from mtlpose.runs import FAILURE_ROT_RAD

__all__ = ["Task", "build_tasks", "pose_metrics", "summarize_pose"]


class Task(abc.ABC):
    """Base of the P, H, B and S tasks.

    Class attributes:
        code: one letter (the paper's P, H, B, S) used in configuration names, run names, metric keys.
        produces_pose: the decoder returns a pose (``R``, ``t``, ``ok``); such tasks get the SPEED
            metrics (:func:`summarize_pose`: ``speed_median``, ``speed_iqr``, ``failures``, ...), stay
            in the deployed model, and are the heads the sweep and the report compare; the others
            are auxiliary.
        labels: optional labels (:data:`mtlpose.data.dataset.OPTIONAL_LABELS`, e.g. ``mask``) the
            targets need; a dataset without them is refused before training.
        target_keys: the sample keys :meth:`build_targets` adds.
        headline: the summary metric that stands for the task in tables (``<code>/<headline>``).
        higher_is_better: the headline's direction.

    Attributes:
        name: the task's key in ``cfg.tasks`` (set by :func:`build_tasks`).
        info: the data facts (keypoints, input size), set by :meth:`setup`.
    """

    code: ClassVar[str]
    produces_pose: ClassVar[bool] = False
    labels: ClassVar[tuple[str, ...]] = ()
    target_keys: ClassVar[tuple[str, ...]] = ()
    headline: ClassVar[str] = "speed_median"
    higher_is_better: ClassVar[bool] = False

    def __init__(self) -> None:
        self.name = type(self).__name__
        self.info: DataInfo | None = None

    def setup(self, info: DataInfo) -> None:
        """Receive what only the data knows (keypoint count, body keypoints, input size)."""
        self.info = info

    def build_targets(self, labels: Labels) -> dict[str, np.ndarray]:
        """This task's training targets of one image (keys :attr:`target_keys`), from its labels.

        Runs in the data loader's workers, so it must not touch the network. The labels every
        sample carries (pose, ``keypoints``, ``visible``, ``box``, ``K``) need no target.
        """
        return {}

    def collate(self, key: str, values: Sequence[Tensor]) -> Tensor:
        """A batch of one of this task's targets (default: stacked along a new first axis)."""
        return torch.stack(list(values))

    @abc.abstractmethod
    def build_head(self, channels: int, strides: Sequence[int]) -> nn.Module:
        """The head: takes the neck's 6 maps (B, channels, H/s, W/s), s in ``strides``; returns ``pred``."""

    @abc.abstractmethod
    def loss(self, pred, batch: Mapping[str, Tensor]) -> Tensor:
        """Scalar training loss (attached to the graph; finite even without positive anchors)."""

    @abc.abstractmethod
    def decode(self, pred, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """Predictions in label units, from this head's ``pred`` alone."""

    @abc.abstractmethod
    def metrics(self, decoded: Mapping[str, Tensor], batch: Mapping[str, Tensor]) -> dict[str, np.ndarray]:
        """Per-image errors: each value a (B,) array."""

    def summarize(self, per_image: Mapping[str, np.ndarray]) -> dict[str, float]:
        """Aggregates over a split: median and mean of every per-image error."""
        out = {}
        for key, v in per_image.items():
            out[f"{key}_median"] = float(np.median(v))
            out[f"{key}_mean"] = float(np.mean(v))
        return out

    def panels(self, decoded, batch, i: int, image: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Figure panels for image ``i``: (title, ground truth, prediction), each (H, W) or (H, W, 3)."""
        return []


def pose_metrics(R: Tensor, t: Tensor, ok: Tensor, batch: Mapping[str, Tensor]) -> dict[str, np.ndarray]:
    """Per-image SPEED errors of a pose output against the labels.

    Args:
        R: (B, 3, 3) predicted rotation, body to camera.
        t: (B, 3) predicted translation, metres.
        ok: (B,) bool; False marks a failure, scored as rotation error pi and translation error ||t||
            (a zero translation), so failures count in medians and means instead of being dropped.
        batch: labels ``q`` (B, 4) and ``t`` (B, 3).

    Returns:
        (B,) float64 arrays ``rot_rad``, ``rot_deg``, ``trans_m``, ``trans_rel``, ``speed``,
        ``speed_thresholded`` (SPEC2021's score for SPEED+'s lightbox/sunlamp), ``failure``.
    """
    R_true = quaternion_to_rotation_matrix(batch["q"].double())
    t_true = batch["t"].double()
    okd = ok.to(R_true.device)
    R = torch.where(okd[:, None, None], R.double().to(R_true.device), R_true)
    t = torch.where(okd[:, None], t.double().to(t_true.device), torch.zeros_like(t_true))
    s = speed_score(R, t, R_true, t_true)
    fail = ~okd
    s["rot_rad"] = torch.where(fail, torch.full_like(s["rot_rad"], FAILURE_ROT_RAD), s["rot_rad"])
    s["rot_deg"] = torch.rad2deg(s["rot_rad"])
    s["speed"] = s["rot_rad"] + s["trans_rel"]
    s["speed_thresholded"] = thresholded_speed(s["rot_rad"], s["trans_rel"])
    out = {k: v.detach().cpu().numpy() for k, v in s.items()}
    out["failure"] = fail.cpu().numpy().astype(np.float64)
    return out


def summarize_pose(per_image: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Median, IQR and mean of each SPEED error (the paper's and Kelvins'; ``speed_thresholded_mean``
    is SPEC2021's score of a HIL domain), plus the failure count."""
    out = {}
    for key in ("speed", "speed_thresholded", "rot_deg", "rot_rad", "trans_m", "trans_rel"):
        v = np.asarray(per_image[key])
        q1, med, q3 = np.percentile(v, [25, 50, 75])
        out[f"{key}_median"] = float(med)
        out[f"{key}_iqr"] = float(q3 - q1)
        out[f"{key}_mean"] = float(v.mean())
    out["failures"] = float(np.sum(per_image["failure"]))
    return out


def build_tasks(tasks_cfg: Mapping) -> list[Task]:
    """Instantiate ``cfg.tasks`` (name -> config with ``_target_``) in order; each task keeps its name."""
    from hydra.utils import instantiate

    tasks = []
    for name, cfg in tasks_cfg.items():
        task = instantiate(cfg)
        if not isinstance(task, Task):
            raise TypeError(f"cfg.tasks.{name} built a {type(task).__name__}, not a Task")
        task.name = name
        tasks.append(task)
    codes = [t.code for t in tasks]
    if len(set(codes)) != len(codes):
        raise ValueError(f"two tasks share a code: {codes}")
    return tasks
