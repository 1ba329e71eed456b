"""The label prior: the score of a predictor that ignores the image.

It outputs, for every test image, the mean training attitude (the chordal L2 mean of the rotation
matrices, projected onto SO(3) by SVD) and the mean training translation. A trained network that
does not beat it has learnt the label distribution, not the images; an untrained network's H output
fails on every image and so scores pi + 1, which is why ``eval_untrained`` reports both.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from mtlpose.data.format import Record
from mtlpose.geometry import quaternion_to_rotation_matrix
from mtlpose.tasks.base import pose_metrics, summarize_pose

__all__ = ["mean_rotation", "prior_metrics"]


def mean_rotation(R: torch.Tensor) -> torch.Tensor:
    """Chordal L2 mean of (N, 3, 3) rotations: the rotation nearest to their arithmetic mean."""
    U, _, Vh = torch.linalg.svd(R.mean(0))
    D = torch.eye(3, dtype=R.dtype)
    D[2, 2] = torch.sign(torch.linalg.det(U @ Vh))
    return U @ D @ Vh


def _labels(records: Sequence[Record]) -> tuple[torch.Tensor, torch.Tensor]:
    q = torch.tensor([r.q_vbs2tango_true for r in records], dtype=torch.float64)
    t = torch.tensor([r.r_Vo2To_vbs_true for r in records], dtype=torch.float64)
    return q, t


def prior_metrics(train: Sequence[Record], test: Sequence[Record]) -> dict[str, float]:
    """SPEED summary (as :func:`summarize_pose`) of the label prior of ``train`` scored on ``test``."""
    if not train or not test:
        raise ValueError("the label prior needs a non-empty training and test split")
    q_train, t_train = _labels(train)
    q_test, t_test = _labels(test)
    R = mean_rotation(quaternion_to_rotation_matrix(q_train))
    n = len(test)
    per_image = pose_metrics(
        R.expand(n, 3, 3),
        t_train.mean(0).expand(n, 3),
        torch.ones(n, dtype=torch.bool),
        {"q": q_test, "t": t_test},
    )
    return summarize_pose(per_image)
