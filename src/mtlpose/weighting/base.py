"""The loss-weighting interface: a strategy turns the active tasks' losses into one update.

A strategy is one file here plus one ``conf/weighting/<name>.yaml`` (``_target_`` + hyper-parameters).
The training module never asks which strategy it holds: every step it calls
:meth:`Weighting.backward`, then steps the optimiser, then calls every hook unconditionally.

Both families fit the same call:

* loss-level (EW, RLW, DWA, UW, FAMO, ...): ``backward`` forms ``sum_k w_k L_k`` and calls
  ``ctx.backward`` once;
* gradient-level (PCGrad, CAGrad, IMTL-G, Aligned-MTL, ...): subclasses of
  :class:`GradientWeighting` only map the (T, P) per-task gradients of ``ctx.shared_params`` to
  weights; the base runs the T backward passes and writes the shared ``.grad``. GradNorm, which
  needs only gradient norms of the last shared layer, does its own cheaper backward.

Conventions every strategy keeps:

* the scale (weights summing to T, EW's sum, or to 1) is stated in the strategy's docstring;
* a single task gives weight 1 and the plain loss gradient (:meth:`Weighting.sum_backward`);
* gradients a strategy computes itself are unscaled (divided by ``ctx.grad_scale``) before any norm
  or solver, and gradients it writes are scaled back;
* all state (loss history, logits, their Adam moments, generator states) is in the strategy's
  ``state_dict`` (buffers, parameters, ``get_extra_state``) and so in every checkpoint; learnable
  ``nn.Parameter`` s are stepped by the model's optimiser in their own group, while logits that a
  strategy steps itself (FAMO, GradNorm) use :class:`AdamLogits` buffers.

The module runs Lightning's manual optimisation for every strategy, so both families share one
training step.

Data parallel (DDP): every rank must hold the same strategy state and apply the same weights, or
the ranks' weights drift apart (GradNorm's logits, DWA's epoch means, FAMO's logits) while DDP still
averages their gradients. Whatever a strategy derives from losses or gradients therefore goes
through :func:`all_mean` first, so each rank sees the global-batch value a single process would;
RLW's generator is seeded alike on every rank. Gradient-level methods run their per-task passes
without DDP's reducer (``ctx.no_sync``) and average the per-task gradients themselves.
"""

from __future__ import annotations

import abc
import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from mtlpose.parallel import all_mean, world_size

__all__ = [
    "AdamLogits",
    "GradientWeighting",
    "StepContext",
    "Weighting",
    "check_range",
    "flat_gradient",
    "gram",
    "mean_over_ranks",
]


def check_range(key: str, value, *, low=None, high=None, open_low=False, open_high=False) -> None:
    """Raise ``ValueError`` naming ``weighting.<key>`` and its range unless ``value`` lies in it (a
    strategy's constructor checks its yaml's values, so a bad one fails before training)."""
    above = low is None or (value > low if open_low else value >= low)
    below = high is None or (value < high if open_high else value <= high)
    if above and below:
        return
    if low is not None and high is not None:
        span = f"in {'(' if open_low else '['}{low}, {high}{')' if open_high else ']'}"
    elif low is not None:
        span = f"{'>' if open_low else '>='} {low}"
    else:
        span = f"{'<' if open_high else '<='} {high}"
    raise ValueError(f"weighting.{key} must be {span}, got {value}")


def mean_over_ranks(rows: Tensor, params: Sequence[nn.Parameter]) -> Tensor:
    """``rows`` (per-task gradients) averaged over the data-parallel ranks, and every ``.grad`` of
    ``params`` (the heads' gradients of passes that bypassed DDP's reducer) replaced by its mean, in
    one collective: flattened in logical order, reduced, written back in place (one collective a
    parameter would be ~500 a step). ``rows`` itself, detached, in one process."""
    if world_size() == 1:
        return rows.detach()
    grads = [p.grad for p in params if p.grad is not None]
    flat = all_mean(torch.cat([rows.reshape(-1).float(), *(g.reshape(-1).float() for g in grads)]))
    offset = rows.numel()
    for g in grads:
        g.copy_(flat[offset : offset + g.numel()].view(g.shape))
        offset += g.numel()
    return flat[: rows.numel()].view(rows.shape).to(rows.dtype)


@dataclass
class StepContext:
    """What a strategy may use during one training step.

    Attributes:
        backward: runs the backward pass of a scalar loss (Lightning's ``manual_backward``, which
            applies AMP loss scaling); use it for the final backward of every step. Keyword
            arguments go on to ``Tensor.backward`` (``retain_graph=True`` for per-task passes).
        shared_params: parameters shared by all tasks (backbone + neck) that require grad.
        last_shared_params: the parameters of the last shared layer (GradNorm's choice).
        recompute_losses: a no-grad forward on the same batch after the optimiser step; returns the
            (T,) losses (FAMO needs it). Only valid inside :meth:`Weighting.on_after_optimizer_step`.
        step: global optimiser step (0-based).
        epoch: current epoch (0-based).
        grad_scale: AMP loss scale (1.0 without a scaler): gradients a strategy writes itself must be
            multiplied by it, because the optimiser step divides by it.
        no_sync: a context manager that keeps DDP's reducer out of the backward passes inside it
            (a no-op in one process); per-task passes run in it and average by :func:`all_mean`.
        params: every trainable parameter of the model (the heads' gradients of per-task passes are
            averaged over ranks through it).
        features: the shared trunk's outputs as the heads read them, none computed from another
            (the network's ``features``); with ``task_params`` they let a strategy walk each head
            once (GradNorm). Empty: not given.
        task_params: per task, in task order, the trainable parameters only that task's loss
            reaches (its head); with ``shared_params`` they are all of ``params``.
        loss_terms: the T losses before they were stacked into ``losses``. A pass from one walks
            its task's graph alone; a pass from ``losses[k]`` walks every head (the stack's backward
            hands the others a zero gradient, which autograd still propagates). Empty: not given.
        losses: the stack of ``loss_terms`` (what the strategy's ``backward`` receives). A per-task
            pass takes a term only for this tensor, or one :meth:`transformed` made from it: a
            strategy that hands its passes other losses (a transform of its own) gets those.
    """

    backward: Callable[..., None]
    shared_params: list[nn.Parameter]
    last_shared_params: list[nn.Parameter] = field(default_factory=list)
    recompute_losses: Callable[[], Tensor] | None = None
    step: int = 0
    epoch: int = 0
    grad_scale: float = 1.0
    no_sync: Callable[[], contextlib.AbstractContextManager] = contextlib.nullcontext
    params: list[nn.Parameter] = field(default_factory=list)
    features: list[Tensor] = field(default_factory=list)
    task_params: list[list[nn.Parameter]] = field(default_factory=list)
    loss_terms: list[Tensor] = field(default_factory=list)
    losses: Tensor | None = None
    _derived: list[tuple[Tensor, list[Tensor]]] = field(default_factory=list, repr=False)

    def _terms(self, losses: Tensor) -> list[Tensor] | None:
        """The unstacked terms of ``losses`` when it is the context's stack or made from it, else None."""
        if self.loss_terms and losses is self.losses:
            return self.loss_terms
        return next((terms for stack, terms in self._derived if stack is losses), None)

    def loss_of(self, losses: Tensor, k: int) -> Tensor:
        """Task k's loss in ``losses``, for a pass of its own: its unstacked term when ``losses`` is
        the context's stack (or :meth:`transformed` from it), else ``losses[k]``: the same value and
        gradient, by a walk through every head."""
        terms = self._terms(losses)
        return terms[k] if terms is not None else losses[k]

    def transformed(self, losses: Tensor, fn: Callable[[Tensor, int], Tensor]) -> Tensor:
        """``fn(L_k, k)`` of each task's loss, stacked: the losses a strategy's per-task passes
        differentiate instead of ``losses`` (DB-MTL's ``log L_k``), each pass still walking its own
        task's graph alone (:meth:`loss_of`)."""
        base = self._terms(losses)
        terms = [fn(t, k) for k, t in enumerate(base if base is not None else losses.unbind())]
        stack = torch.stack(terms)
        self._derived.append((stack, terms))
        return stack


class Weighting(nn.Module, abc.ABC):
    """Base of every loss-weighting strategy.

    Subclasses implement :meth:`backward`. ``setup`` is called once the task set is known, before
    the optimiser is built, so learnable parameters created there join the optimiser.

    Class attributes:
        param_lr: learning rate of the strategy's own parameters (their own group, no weight decay);
            None means the model's learning rate.
    """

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

    def sum_backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        """Backward of ``sum_k L_k`` (weights 1): what every strategy does with a single task."""
        ctx.backward(losses.sum())
        return torch.ones_like(losses.detach())

    @staticmethod
    def task_gradients(
        losses: Tensor, params: Sequence[nn.Parameter], ctx: StepContext | None = None, scale: float = 1.0
    ) -> Tensor:
        """(T, P) matrix of per-task gradients of ``params`` of ``scale`` x the losses, flattened (graph
        retained); each task's pass from its own term when ``ctx`` gives them."""
        rows = []
        for k in range(losses.shape[0]):
            loss = (ctx.loss_of(losses, k) if ctx is not None else losses[k]) * scale
            grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
            rows.append(flat_gradient(grads, params))
        return torch.stack(rows)

    @staticmethod
    def write_gradient(direction: Tensor, params: Sequence[nn.Parameter], grad_scale: float = 1.0) -> None:
        """Overwrite ``params[i].grad`` with the slices of a flat (P,) direction."""
        offset = 0
        for p in params:
            n = p.numel()
            g = direction[offset : offset + n].view(p.shape).to(p.dtype) * grad_scale
            # A slice viewed as the parameter is NCHW-contiguous, a channels_last parameter is not:
            # fused AdamW walks a gradient in its parameter's memory order, so the gradient is
            # written in the parameter's own layout (empty_like keeps it; copy_ maps the indices).
            if p.grad is None:
                p.grad = torch.empty_like(p).copy_(g)
            else:
                p.grad.copy_(g)
            offset += n

    @staticmethod
    def per_task_backward(losses: Tensor, ctx: StepContext) -> Tensor:
        """One backward pass per task, collecting the shared parameters' gradients.

        Each pass goes through ``ctx.backward`` (so AMP scaling applies and activations do not
        underflow); the shared ``.grad`` is read and cleared after each pass, so on return the shared
        parameters hold no gradient and every other parameter (the heads, disjoint per task) holds
        its own task's unweighted gradient. Costs T backward passes, the graph freed by the last.
        Expects the gradients to have been zeroed before the step. Under DDP the passes bypass the
        reducer and the per-task gradients, and the heads' gradients, are averaged over ranks here.

        Args:
            losses: (T,) unweighted task losses attached to the graph.
            ctx: the step context (``backward``, ``shared_params``, ``grad_scale``).

        Returns:
            (T, P) float32 per-task gradients of ``ctx.shared_params``, flattened, unscaled.
        """
        params = ctx.shared_params
        rows = []
        with ctx.no_sync():
            for k in range(losses.shape[0]):
                ctx.backward(ctx.loss_of(losses, k), retain_graph=k < losses.shape[0] - 1)
                row = []
                for p in params:
                    row.append(p.grad.reshape(-1) if p.grad is not None else p.new_zeros(p.numel()))
                    p.grad = None
                rows.append(torch.cat(row).float() / ctx.grad_scale)
        return mean_over_ranks(torch.stack(rows), ctx.params)


class GradientWeighting(Weighting):
    """Base of gradient-level strategies that combine per-task gradients of the shared parameters.

    One step: T backward passes give the (T, P) matrix ``J`` of shared gradients (heads keep their
    own task's unweighted gradient, as in LibMTL's ``backward`` mode), :meth:`weigh` turns ``J`` into
    weights ``w`` (T,), and ``d = w @ J`` is written into the shared ``.grad`` (times
    ``ctx.grad_scale``, which the optimiser step divides out). The returned weights are those of the
    shared update. A single task takes the plain ``sum_backward`` path (weight 1).
    """

    @abc.abstractmethod
    def weigh(self, grads: Tensor, losses: Tensor) -> Tensor:
        """Weights of the shared update.

        Args:
            grads: (T, P) per-task gradients of the shared parameters, unscaled, float32.
            losses: (T,) this step's unweighted losses, detached.

        Returns:
            (T,) weights ``w`` of the update ``d = sum_k w_k g_k``.
        """

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        if losses.shape[0] == 1:
            return self.sum_backward(losses, ctx)
        grads = self.per_task_backward(losses, ctx)
        weights = self.weigh(grads, losses.detach()).to(grads)
        self.write_gradient(weights @ grads, ctx.shared_params, ctx.grad_scale)
        return weights.to(losses.dtype)


def flat_gradient(grads: Sequence[Tensor | None], params: Sequence[nn.Parameter]) -> Tensor:
    """(P,) the gradients of ``params`` as ``torch.autograd.grad`` returns them (None: unused, zero),
    flattened and concatenated."""
    return torch.cat(
        [
            (g if g is not None else torch.zeros_like(p)).reshape(-1)
            for g, p in zip(grads, params, strict=True)
        ]
    )


def gram(grads: Tensor) -> Tensor:
    """(T, T) Gram matrix ``J J^T`` of (T, P) gradients, in float64 on the CPU (solvers are tiny)."""
    return (grads @ grads.T).double().cpu()


class AdamLogits(nn.Module):
    """A (T,) logit vector with its own Adam step, all state in buffers (checkpointed, moved by ``.to``).

    Same update as ``torch.optim.Adam`` with L2 ``weight_decay`` added to the gradient; used for
    strategy weights that are stepped inside the strategy rather than by the model's optimiser.

    Args:
        num: number of logits (T).
        lr: Adam learning rate.
        weight_decay: L2 coefficient added to the gradient (``torch.optim.Adam`` semantics).
        betas: Adam moment decays.
        eps: Adam denominator epsilon.
    """

    def __init__(
        self,
        num: int,
        *,
        lr: float,
        weight_decay: float = 0.0,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        super().__init__()
        self.lr, self.weight_decay, self.betas, self.eps = lr, weight_decay, tuple(betas), eps
        self.register_buffer("value", torch.zeros(num))
        self.register_buffer("exp_avg", torch.zeros(num))
        self.register_buffer("exp_avg_sq", torch.zeros(num))
        self.register_buffer("steps", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def step(self, grad: Tensor) -> None:
        """One Adam step along the (T,) gradient ``grad``."""
        b1, b2 = self.betas
        grad = grad.to(self.value) + self.weight_decay * self.value
        self.steps += 1
        t = self.steps.item()
        self.exp_avg.lerp_(grad, 1 - b1)
        self.exp_avg_sq.mul_(b2).addcmul_(grad, grad, value=1 - b2)
        denom = (self.exp_avg_sq / (1 - b2**t)).sqrt_().add_(self.eps)
        self.value.addcdiv_(self.exp_avg, denom, value=-self.lr / (1 - b1**t))
