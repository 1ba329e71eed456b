"""Fixed gradient matrices for the tests that weigh a Jacobian directly (no training): seeded
(T, P) matrices for T = 2, 3, 4, in three kinds, each kind with at least one conflicting pair."""

from __future__ import annotations

import torch
from hydra.utils import get_class
from omegaconf import OmegaConf

from mtlpose.paths import CONF
from mtlpose.weighting.base import GradientWeighting

P = 12
KINDS = ("random", "conflicting", "norms")  # Gaussian; rows 1.. against row 0; norms over two decades


def matrix(num_tasks: int, kind: str, seed: int = 0) -> torch.Tensor:
    """(T, P) float32 gradients: Gaussian rows; ``conflicting``: rows 1.. are -0.7 x row 0 plus
    noise; ``norms``: Gaussian rows scaled from 0.1 to 10."""
    gen = torch.Generator().manual_seed(1000 * num_tasks + seed)
    J = torch.randn(num_tasks, P, generator=gen, dtype=torch.float64)
    if kind == "conflicting":
        J[1:] = -0.7 * J[0] + 0.5 * J[1:]
    elif kind == "norms":
        J = J * torch.logspace(-1, 1, num_tasks, dtype=torch.float64)[:, None]
    return J.float()


CASES = [(t, kind) for t in (2, 3, 4) for kind in KINDS]


def case_id(case) -> str:
    return f"T{case[0]}-{case[1]}"


def gradient_strategies() -> list[str]:
    """The yamls of ``conf/weighting/`` whose ``_target_`` is a :class:`GradientWeighting`."""
    names = []
    for path in sorted((CONF / "weighting").glob("*.yaml")):
        if issubclass(get_class(OmegaConf.load(path)._target_), GradientWeighting):
            names.append(path.stem)
    return names
