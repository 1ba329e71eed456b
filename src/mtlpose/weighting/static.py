"""Static: fixed weights per task, ``loss = sum_k w_k L_k`` (the fixed-weight front's cells).

The weights are used as given, not normalised, so the defaults (every weight 1) give EW's loss and
EW's network. The held-fixed twin of a dynamic strategy's cell (``weighting.of=<strategy>``) is this
class with that cell's mean weights over its training steps, which the sweep job reads from the
cell's run before training (:mod:`mtlpose.sweep.front`): whether changing the weights during
training buys anything beyond the weights themselves.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from mtlpose.weighting.base import StepContext, Weighting, check_range


class Static(Weighting):
    """Fixed weights: ``loss = sum_k w_k L_k``. Scale: as given (all 1: EW's sum).

    Args:
        weights: ``{code: weight}`` (``weighting.weights.<code>``); a task not given weighs 1, a code
            the cell does not train is ignored (the yaml lists the four tasks, so that a command line
            sets a weight without ``+`` and Hydra refuses a misspelt code); every weight > 0, finite.
        of: a held-fixed twin: the strategy whose cell's mean weights ``weights`` are (the sweep job
            fills them in before training; None: weights as given).
        source: the run of that cell (filled in with the weights).
    """

    def __init__(
        self, *, weights: Mapping[str, float] | None = None, of: str | None = None, source: str | None = None
    ) -> None:
        super().__init__()
        if of is not None and source is None:
            raise ValueError(
                f"weighting.of={of}: a held-fixed twin's weights are read from its {of} cell's run by "
                "the sweep job (mtlpose-train -m sweep=front); weighting.source names no such run"
            )
        self.of, self.source = of, source
        self.weights = {str(k): float(v) for k, v in (weights or {}).items()}
        for code, w in self.weights.items():
            check_range(f"weights.{code}", w, low=0.0, open_low=True, high=float("inf"), open_high=True)
        self.register_buffer("w", torch.ones(0), persistent=False)

    def setup(self, task_codes: Sequence[str]) -> None:
        super().setup(task_codes)
        self.w = torch.tensor([self.weights.get(c, 1.0) for c in self.task_codes])

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        weights = self.w.to(losses)
        ctx.backward((weights * losses).sum())
        return weights.detach()
