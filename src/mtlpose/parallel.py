"""Data-parallel ranks as the training code sees them: how many, means over them, and the global
batch's loss normalisers.

Under DDP each rank holds a shard of the global batch and the reducer averages the ranks' gradients.
That average is one process's gradient only where each rank's loss is its share of the global
batch's loss: a loss that is a mean over images is, a loss summed over anchors and divided by this
rank's count of positive anchors is not (the mean of ``S_r / n_r`` is not ``sum S_r / sum n_r``).
:func:`count_normaliser` gives such a loss the global count, as detection libraries do, inside
:func:`global_batch` (the training step): an evaluation outside it may run on one rank alone (the
untrained network's reference scores), where a collective would wait for ranks that never come.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch.distributed as dist
from torch import Tensor

__all__ = ["all_mean", "count_normaliser", "global_batch", "world_size"]

_in_step = False


def world_size() -> int:
    """Number of data-parallel ranks (1 without an initialised process group)."""
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def all_mean(x: Tensor) -> Tensor:
    """Mean of ``x`` over the data-parallel ranks (``x`` itself in one process), detached.

    Every rank must call it at the same point: it is a collective.
    """
    n = world_size()
    if n == 1:
        return x.detach()
    y = x.detach().clone()
    dist.all_reduce(y, op=dist.ReduceOp.SUM)
    return y / n


@contextlib.contextmanager
def global_batch() -> Iterator[None]:
    """Inside it (every rank's training step, at the same points), :func:`count_normaliser` counts
    over the global batch."""
    global _in_step
    before, _in_step = _in_step, True
    try:
        yield
    finally:
        _in_step = before


def count_normaliser(count: Tensor) -> Tensor:
    """The divisor of a loss summed over this rank's images and normalised by a count over the batch
    (its positive anchors): ``max(count, 1)`` in one process; under DDP inside :func:`global_batch`,
    ``max(global count, 1) / ranks``, so that the ranks' mean loss, whose gradient the reducer
    averages, is the global batch's sum over the global count. Detached (a count has no gradient)."""
    count = count.detach().float()
    if not _in_step or world_size() == 1:
        return count.clamp(min=1.0)
    return (all_mean(count) * world_size()).clamp(min=1.0) / world_size()
