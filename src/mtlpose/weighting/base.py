"""The loss-weighting interface: a strategy turns the active tasks' losses into one update.

A strategy is one file here plus one ``conf/weighting/<name>.yaml`` (``_target_`` + hyper-parameters).
The training module never asks which strategy it holds: every step it calls
:meth:`Weighting.backward`, then steps the optimiser, then calls every hook unconditionally.

Both families fit the same call:

* loss-level (EW, RLW, DWA, UW, FAMO, ...): ``backward`` forms ``sum_k w_k L_k`` and calls
  ``ctx.backward`` once;
* gradient-level (GradNorm, PCGrad, CAGrad, ...): ``backward`` takes per-task gradients of
  ``ctx.shared_params`` (helpers below), combines them and writes the shared ``.grad``.

The module runs Lightning's manual optimisation for every strategy, so both families share one
training step. State (loss history, learnable logits, their optimiser) lives in the module's
``state_dict`` (buffers, parameters, ``get_extra_state``) and so in every checkpoint.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn


@dataclass
class StepContext:
    """What a strategy may use during one training step.

    Attributes:
        backward: runs the backward pass of a scalar loss (Lightning's ``manual_backward``, which
            applies AMP loss scaling); use it for the final backward of every step.
        shared_params: parameters shared by all tasks (backbone + neck) that require grad.
        last_shared_params: the parameters of the last shared layer (GradNorm's choice).
        recompute_losses: a no-grad forward on the same batch after the optimiser step; returns the
            (T,) losses (FAMO needs it). Only valid inside :meth:`Weighting.on_after_optimizer_step`.
        step: global optimiser step (0-based).
        epoch: current epoch (0-based).
        grad_scale: AMP loss scale (1.0 without a scaler): gradients a strategy writes itself must be
            multiplied by it, because the optimiser step divides by it.
    """

    backward: Callable[[Tensor], None]
    shared_params: list[nn.Parameter]
    last_shared_params: list[nn.Parameter] = field(default_factory=list)
    recompute_losses: Callable[[], Tensor] | None = None
    step: int = 0
    epoch: int = 0
    grad_scale: float = 1.0


class Weighting(nn.Module, abc.ABC):
    """Base of every loss-weighting strategy.

    Subclasses implement :meth:`backward`. ``setup`` is called once the task set is known, before
    the optimiser is built, so learnable parameters created there join the optimiser.

    Class attributes:
        requires_grads: True for gradient-level methods (per-task gradients each step).
        param_lr: learning rate of the strategy's own parameters (their own group, no weight decay);
            None means the model's learning rate.
    """

    requires_grads: bool = False
    param_lr: float | None = None

    def __init__(self) -> None:
        super().__init__()
        self.task_codes: list[str] = []

    @property
    def num_tasks(self) -> int:
        return len(self.task_codes)

    def setup(self, task_codes: Sequence[str]) -> None:
        """Called once with the active tasks' codes (e.g. ``["P", "H"]``), in loss order."""
        self.task_codes = list(task_codes)

    @abc.abstractmethod
    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        """Run this step's backward pass.

        Args:
            losses: (T,) unweighted task losses, in ``task_codes`` order, attached to the graph.
            ctx: the step context.

        Returns:
            (T,) the weights applied this step, detached (logged as ``weight/<code>``).
        """

    def on_after_optimizer_step(self, losses: Tensor, ctx: StepContext) -> None:
        """After ``optimizer.step()``; ``losses`` are this step's (detached) losses."""

    def on_train_epoch_end(self, epoch: int, mean_losses: Tensor) -> None:
        """After each training epoch with the (T,) unweighted per-task mean training losses."""

    # -- helpers for gradient-level strategies -------------------------------------------------

    @staticmethod
    def task_gradients(losses: Tensor, params: Sequence[nn.Parameter]) -> Tensor:
        """(T, P) matrix of per-task gradients of ``params``, flattened (graph retained)."""
        rows = []
        for k in range(losses.shape[0]):
            grads = torch.autograd.grad(losses[k], params, retain_graph=True, allow_unused=True)
            rows.append(
                torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1) for g, p in zip(grads, params)])
            )
        return torch.stack(rows)

    @staticmethod
    def write_gradient(direction: Tensor, params: Sequence[nn.Parameter], grad_scale: float = 1.0) -> None:
        """Overwrite ``params[i].grad`` with the slices of a flat (P,) direction."""
        offset = 0
        for p in params:
            n = p.numel()
            g = direction[offset : offset + n].view_as(p).to(p.dtype) * grad_scale
            p.grad = g.clone() if p.grad is None else p.grad.copy_(g)
            offset += n
