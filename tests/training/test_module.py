"""Every task configuration of conf/tasks builds and trains one step; the strategy hooks are called."""

import pytest
import torch

from mtlpose.paths import CONF
from mtlpose.training.module import MTLModule
from mtlpose.training.train import build as train_build
from mtlpose.weighting.base import Weighting
from tests.helpers.configs import compose_config
from tests.helpers.overrides import TINY_MODEL
from tests.helpers.trainers import bare_trainer

TINY = TINY_MODEL

CONFIGS = sorted(p.stem for p in (CONF / "tasks").glob("*.yaml"))


@pytest.fixture(scope="module")
def batch(toy_root):
    """A training batch with every task's targets (PHBS), from the entry point's own ``build``."""
    _, dm = train_build(
        compose_config("train", ["tasks=phbs", f"data.root={toy_root}", *TINY, "data.batch_size=2"])
    )
    dm.setup("fit")
    return next(iter(dm.train_dataloader()))


def build(cfg):
    """The tasks and network of a composed config, built by the entry point's own ``build``."""
    module, _ = train_build(cfg)
    return module.tasks, module.net


@pytest.mark.parametrize("choice", CONFIGS)
def test_forward_backward_every_configuration(choice, batch, make_cfg, toy_root):
    cfg = make_cfg([f"tasks={choice}", f"data.root={toy_root}", *TINY])
    tasks, net = build(cfg)
    assert "".join(t.code for t in tasks).lower() == choice  # the file name spells the heads it builds
    assert set(net.heads) == set(cfg.tasks)
    out = net(batch["image"])
    losses = torch.stack([t.loss(out[t.name], batch) for t in tasks])
    assert losses.shape == (len(tasks),) and torch.isfinite(losses).all()
    losses.sum().backward()
    for name, head in net.heads.items():
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters()), name
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.backbone.parameters())


class Recorder(Weighting):
    """A strategy with a learnable parameter that records every call the module makes."""

    param_lr = 0.123

    def __init__(self):
        super().__init__()
        self.calls = []

    def setup(self, task_codes):
        super().setup(task_codes)
        self.logit = torch.nn.Parameter(torch.zeros(len(task_codes)))

    def backward(self, losses, ctx):
        self.calls.append(("backward", ctx.step, len(ctx.shared_params), len(ctx.last_shared_params)))
        w = torch.softmax(self.logit, 0) * len(losses)
        ctx.backward((w * losses).sum())
        return w.detach()

    def on_after_optimizer_step(self, losses, ctx):
        self.calls.append(("after", ctx.step, tuple(ctx.recompute_losses().shape)))

    def on_train_epoch_end(self, epoch, mean_losses):
        self.calls.append(("epoch_end", epoch, tuple(mean_losses.shape)))


def test_strategy_hooks_and_param_group(toy_root, make_cfg, tmp_path):
    cfg = make_cfg(
        [
            "tasks=ph",
            f"data.root={toy_root}",
            *TINY,
            "data.batch_size=4",
            f"weighting._target_={__name__}.Recorder",
            "model.optim.lr=1e-3",
            "model.optim.weight_decay=0.0",
            "model.optim.milestones=[0.5]",
            "model.optim.gamma=0.1",
            "model.optim.grad_clip=1.0",
            "trainer.max_epochs=2",
        ]
    )
    module, dm = train_build(cfg)
    net, strategy = module.net, module.weighting
    assert isinstance(strategy, Recorder)
    # A bare trainer, not the run's: this test is about the module's step and the strategy's hooks,
    # without the run's logger and callbacks.
    trainer = bare_trainer(
        max_epochs=2, limit_train_batches=2, limit_val_batches=1, default_root_dir=tmp_path
    )
    trainer.fit(module, datamodule=dm)
    kinds = [c[0] for c in strategy.calls]
    assert kinds == ["backward", "after", "backward", "after", "epoch_end"] * 2
    assert strategy.calls[4] == ("epoch_end", 0, (2,))
    assert strategy.calls[1][2] == (2,)
    assert strategy.calls[0][2] == len(net.shared_params()) and strategy.calls[0][3] > 0
    opt = trainer.optimizers[0]
    assert opt.param_groups[1]["lr"] == pytest.approx(0.123 * 0.1)  # own group, decayed at 50 %
    assert opt.param_groups[1]["params"][0] is strategy.logit
    assert strategy.logit.abs().sum() > 0  # trained by the optimiser
    assert trainer.global_step == 4
    assert (
        "val/H/speed_median" in trainer.callback_metrics and "val/P/speed_median" in trainer.callback_metrics
    )


@pytest.mark.parametrize("grad_scale", [1.0, 1024.0])
def test_gradnorm_walks_each_head_once_with_the_two_pass_gradients(batch, make_cfg, toy_root, grad_scale):
    """GradNorm's one-walk backward on the real network (PHBS, NHWC, a frozen stage): the gradient of
    every parameter and the norms of the last shared layer are those of the two-pass order (the norms
    by T partial passes, then the full backward of ``sum_k w_k L_k``), under an AMP loss scale too."""
    from mtlpose.weighting.base import StepContext
    from mtlpose.weighting.gradnorm import GradNorm, _walks_heads_once

    cfg = make_cfg(
        [f"data.root={toy_root}", *TINY, "tasks=phbs", "model.backbone.freeze=1", "model.channels_last=true"]
    )
    module, _ = train_build(cfg)
    net, tasks = module.net, module.tasks
    weights = torch.tensor([0.5, 1.5, 0.8, 1.2])

    def step():
        net.zero_grad(set_to_none=True)
        feats = net.features(batch["image"])
        terms = module.loss_terms(net.run_heads(feats), batch)
        return feats, terms, torch.stack(terms)

    layer = net.last_shared_params()
    _, _, losses = step()
    expect_norms = GradNorm._grad_norms(losses, layer, 1.0)
    ((weights * losses).sum() * grad_scale).backward()
    expect = {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}

    feats, terms, losses = step()
    ctx = StepContext(
        backward=lambda loss, **kw: (loss * grad_scale).backward(**kw),  # as the AMP plugin's
        shared_params=net.shared_params(),
        last_shared_params=layer,
        grad_scale=grad_scale,
        params=[p for p in net.parameters() if p.requires_grad],
        features=feats,
        loss_terms=terms,
        task_params=[[p for p in net.heads[t.name].parameters() if p.requires_grad] for t in tasks],
    )
    assert _walks_heads_once(ctx, layer)
    norms = GradNorm._backward_once(losses, weights, layer, ctx)
    torch.testing.assert_close(norms, expect_norms, rtol=1e-5, atol=1e-8)
    got = {n: p.grad for n, p in net.named_parameters() if p.grad is not None}
    assert got.keys() == expect.keys() and len(got) > 100
    # float32 sums in another order: equal within a few 1e-6 of the largest gradient (the biases
    # before a batch norm have a gradient of 0 up to such rounding)
    atol = 2e-6 * max(float(g.abs().max()) for g in expect.values())
    for name, g in got.items():
        torch.testing.assert_close(g, expect[name], rtol=1e-4, atol=atol)
        assert g.stride() == net.get_parameter(name).stride(), name  # the layout the fused AdamW reads

    ctx.task_params = ctx.task_params[1:]  # a parameter no task owns: the two-pass order instead
    assert not _walks_heads_once(ctx, layer)


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("scale", [None, 1024.0])  # bf16 (no scaler) and 16-mixed (a loss scaler)
def test_value_clipping_acts_on_true_gradients_with_any_optimizer_and_precision(fused, scale):
    """The module clips itself: a fused AdamW (one Lightning's clipping refuses under mixed precision)
    is unscaled first and steps once with the clipped true gradients, as a plain AdamW on them."""
    from types import SimpleNamespace

    torch.manual_seed(0)
    true_grads = [torch.randn(5, 3) * 4, torch.randn(7) * 4]  # total norm ~20: clipped to 1
    params = [torch.nn.Parameter(torch.randn_like(g)) for g in true_grads]
    start = [p.detach().clone() for p in params]
    opt = torch.optim.AdamW(params, lr=0.1, fused=fused)
    scaler = torch.amp.GradScaler("cpu", init_scale=scale) if scale else None
    if scaler is not None:
        scaler.scale(torch.zeros(()))  # its scale tensor exists once a loss was scaled
    for p, g in zip(params, true_grads, strict=True):
        p.grad = g * (scale or 1.0)
    fake = SimpleNamespace(
        grad_clip=1.0, trainer=SimpleNamespace(precision_plugin=SimpleNamespace(scaler=scaler))
    )
    if scaler is not None and not fused:
        scaler.unscale_(opt)  # Lightning does it before the hook for an optimizer that cannot
    MTLModule.on_before_optimizer_step(fake, opt)
    (scaler.step(opt) if scaler is not None else opt.step())
    # the reference: the true gradients clipped by hand to norm 1, one plain AdamW step
    norm = torch.sqrt(sum((g**2).sum() for g in true_grads))
    ref = [torch.nn.Parameter(s.clone()) for s in start]
    for r, g in zip(ref, true_grads, strict=True):
        r.grad = g / norm
    torch.optim.AdamW(ref, lr=0.1).step()
    for p, r in zip(params, ref, strict=True):
        torch.testing.assert_close(p.detach(), r.detach(), rtol=1e-5, atol=1e-6)
