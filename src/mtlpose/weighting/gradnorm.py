"""GradNorm: gradient normalisation (Chen et al., "GradNorm: gradient normalization for adaptive loss
balancing in deep multitask networks", ICML 2018).

Each step, with ``W`` the last shared layer, ``G_k = ||grad_W (w_k L_k)||``, ``Gbar = mean_k G_k``,
the inverse training rate ``Ltilde_k = L_k / L_k(0)`` and ``r_k = Ltilde_k / mean Ltilde``, the
weights descend ``L_grad = sum_k |G_k - const(Gbar r_k^alpha)|`` (the target held constant, as in
the paper), while the network descends ``sum_k w_k L_k`` with ``w`` held constant.

Choices where implementations differ (see the strategy's docstring):
* layer: the paper's last shared layer, ``ctx.last_shared_params`` (the module passes the output
  layer of the neck, the last layer all heads share); all shared parameters when that is empty;
* weights: ``w = T * softmax(s)`` (positive, sum T by construction, as LibMTL), not raw weights
  renormalised after each step, which can go negative;
* optimiser: an internal Adam on ``s`` (own learning rate, no weight decay), stepped every step
  inside :meth:`GradNorm.backward`, independent of the model's optimiser, scheduler and clipping;
* ``L(0)``: the epoch-0 mean (LibMTL, which trains epoch 0 with equal weights; the config's
  default), or the first step's losses (the paper's ``L_i(0)``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from mtlpose.parallel import all_mean
from mtlpose.weighting.base import (
    AdamLogits,
    StepContext,
    Weighting,
    check_range,
    flat_gradient,
    mean_over_ranks,
)

_INITIAL_LOSS = ("first_step", "epoch_mean")


class GradNorm(Weighting):
    """GradNorm on the last shared layer with softmax-parameterised weights.

    Scale: the weights are positive and sum to T (EW's sum convention; weights 1 at the start).
    The heads and the shared layers all get ``grad sum_k w_k L_k`` (the paper weights the heads
    too, unlike LibMTL). Norms are computed on unscaled gradients: the per-task losses are scaled by
    ``ctx.grad_scale`` before differentiation (no fp16 underflow) and the norms divided by it;
    a step whose norms are not finite (an AMP overflow step) leaves the weights unchanged.
    Cost: with the step context's shared features, each head's backward once (as under EW) plus T
    vector-Jacobian products of the last shared layer (:meth:`_backward_once`); without them, T
    partial backward passes down to the last shared layer plus the usual full backward (measured
    by ``bench/gradnorm_step.py``, figures in ``docs/measurements.md``).
    State (checkpointed buffers): the logits and their Adam moments, ``L(0)``. With one task the
    weight is 1 and no norm is computed.

    ``initial_loss``: ``first_step`` takes ``L(0)`` from the first training step (the paper's
    ``L_i(0)``), so the weights adapt from the start. ``epoch_mean`` (LibMTL's choice, the grids')
    uses the mean of epoch 0 and trains epoch 0 with weights 1. An untrained head's first loss is
    not its scale during training (H's is several times its epoch-0 mean), so from the first step
    H reads as the fastest learner and loses weight (measured in ``docs/measurements.md``).

    ``update_every``: the paper updates the weights every step (1). The norms cost T vector-Jacobian
    products of the last shared layer (T partial backward passes without the shared features);
    updating every N steps divides that cost by N, the weights held in between.

    Args:
        alpha: restoring-force exponent (1.5 in the paper for NYUv2).
        lr: Adam learning rate of the logits ``s``.
        initial_loss: ``first_step`` or ``epoch_mean``.
        update_every: update the weights on steps where ``ctx.step % update_every == 0``.
    """

    def __init__(self, *, alpha: float, lr: float, initial_loss: str, update_every: int) -> None:
        super().__init__()
        if initial_loss not in _INITIAL_LOSS:
            raise ValueError(f"weighting.initial_loss must be one of {_INITIAL_LOSS}, got {initial_loss!r}")
        check_range("alpha", alpha, low=0)
        check_range("lr", lr, low=0, open_low=True)
        check_range("update_every", update_every, low=1)
        self.alpha, self.lr, self.initial_loss, self.update_every = alpha, lr, initial_loss, update_every

    def setup(self, task_codes: Sequence[str]) -> None:
        super().setup(task_codes)
        self.logits = AdamLogits(self.num_tasks, lr=self.lr)
        self.register_buffer("initial_losses", torch.zeros(self.num_tasks))
        self.register_buffer("has_initial", torch.zeros((), dtype=torch.bool))

    def current_weights(self) -> Tensor:
        """(T,) the weights of the next step: ``T * softmax(s)``."""
        return self.num_tasks * torch.softmax(self.logits.value, dim=0)

    def backward(self, losses: Tensor, ctx: StepContext) -> Tensor:
        if losses.shape[0] == 1:
            return self.sum_backward(losses, ctx)
        weights = self.current_weights().to(losses)
        if not self.has_initial:
            if self.initial_loss == "epoch_mean":
                ctx.backward((weights * losses).sum())
                return weights
            self.initial_losses.copy_(all_mean(losses))
            self.has_initial.fill_(True)
        if ctx.step % self.update_every:
            ctx.backward((weights * losses).sum())
            return weights
        layer = ctx.last_shared_params or ctx.shared_params
        if _walks_heads_once(ctx, layer):
            norms = self._backward_once(losses, weights, layer, ctx)
        else:
            norms = self._grad_norms(losses, layer, ctx.grad_scale, ctx)
            ctx.backward((weights * losses).sum())
        self._update(all_mean(losses), norms)
        return weights

    def on_train_epoch_end(self, epoch: int, mean_losses: Tensor) -> None:
        if self.initial_loss == "epoch_mean" and not self.has_initial:
            self.initial_losses.copy_(all_mean(mean_losses))
            self.has_initial.fill_(True)

    @staticmethod
    def _grad_norms(
        losses: Tensor, params: Sequence[nn.Parameter], grad_scale: float, ctx: StepContext | None = None
    ) -> Tensor:
        """(T,) norms ``||grad_params L_k||`` of the unscaled per-task gradients.

        Under DDP, of the rank-averaged gradients (the global batch's), not an average of norms.
        """
        grads = Weighting.task_gradients(losses, params, ctx, scale=grad_scale).float()
        return (all_mean(grads) / grad_scale).norm(dim=1)

    @staticmethod
    def _backward_once(
        losses: Tensor, weights: Tensor, layer: Sequence[nn.Parameter], ctx: StepContext
    ) -> Tensor:
        """The step's backward of ``sum_k w_k L_k`` and the (T,) norms ``||grad_layer L_k||``, each
        head walked once (the two-pass order walks every head twice: once for the norms, once more in
        the full backward; at stride-4 map heads that is most of GradNorm's cost).

        Task k's pass stops at the shared features: it gives its head's gradient and ``g_k``, the
        features' gradient; the norm is the layer's vector-Jacobian product at ``g_k`` (one layer
        deep), and the shared trunk is walked once, at ``sum_k w_k g_k`` (the backward of
        ``sum_i <F_i, sum_k w_k g_k>`` through ``ctx.backward``). The same gradients as the two-pass
        order up to rounding. The passes bypass DDP's reducer and every gradient is averaged
        over ranks here, as :meth:`Weighting.per_task_backward` does.
        """
        feats, scale, w = ctx.features, ctx.grad_scale, weights.detach().tolist()
        at_feats = [torch.zeros_like(f, dtype=torch.float32) for f in feats]  # unscaled
        rows = []
        with ctx.no_sync():
            for k, head in enumerate(ctx.task_params):
                grads = torch.autograd.grad(
                    ctx.loss_of(losses, k) * scale, [*feats, *head], retain_graph=True, allow_unused=True
                )
                g_feats = [
                    torch.zeros_like(f) if g is None else g
                    for g, f in zip(grads[: len(feats)], feats, strict=True)
                ]
                g_layer = torch.autograd.grad(feats, layer, g_feats, retain_graph=True, allow_unused=True)
                rows.append(flat_gradient(g_layer, layer).float())
                for p, g in zip(head, grads[len(feats) :], strict=True):
                    if g is None:
                        continue
                    if p.grad is None:  # in the parameter's own layout (the fused optimiser reads strides)
                        p.grad = torch.zeros_like(p)
                    p.grad.add_(g, alpha=w[k])
                for acc, g in zip(at_feats, g_feats, strict=True):
                    acc.add_(g.float(), alpha=w[k] / scale)
            # The shared trunk, once, at sum_k w_k g_k, through ctx.backward: the AMP scaler scales it
            # (and so knows the step was scaled) and the step's backward hooks run; frees the graph.
            ctx.backward(sum((f.float() * acc).sum() for f, acc in zip(feats, at_feats, strict=True)))
        return (mean_over_ranks(torch.stack(rows), ctx.params) / scale).norm(dim=1)

    def _update(self, losses: Tensor, norms: Tensor) -> None:
        """One Adam step of the logits on ``L_grad``, given (T,) losses and (T,) gradient norms."""
        norms = norms.to(self.logits.value)
        if not (torch.isfinite(norms).all() and (self.initial_losses > 0).all()):
            return
        with torch.enable_grad():
            logits = self.logits.value.detach().requires_grad_()
            g = self.num_tasks * torch.softmax(logits, dim=0) * norms
            ratio = losses.to(norms) / self.initial_losses
            target = (g.mean() * (ratio / ratio.mean()) ** self.alpha).detach()
            (grad,) = torch.autograd.grad((g - target).abs().sum(), logits)
        self.logits.step(grad)


def _walks_heads_once(ctx: StepContext, layer: Sequence[nn.Parameter]) -> bool:
    """Whether the step context allows :meth:`GradNorm._backward_once`: the shared features given and
    differentiable, and every trainable parameter either shared or one task's own."""
    if not (ctx.features and ctx.task_params and layer) or not all(f.requires_grad for f in ctx.features):
        return False
    owned = {id(p) for p in ctx.shared_params} | {id(p) for ps in ctx.task_params for p in ps}
    return all(id(p) in owned for p in ctx.params)
