"""Contract of every ``conf/weighting/*.yaml``, trained through the real ``MTLModule`` by a real
``lightning.Trainer`` (manual optimisation, clipping, LR schedule, the strategy hooks): it composes,
trains, resumes from a Lightning checkpoint with the uninterrupted run's weights, reduces to weight
1 and the plain gradient for a single task, and is invariant to the AMP loss scale."""

import lightning as L
import pytest
import torch

from mtlpose.weighting.base import Weighting
from tests.weighting.toy import BATCH, EPOCHS, GAMMA, LR, MILESTONES, SIZE, STRATEGIES, LossScale, fit

NAMES = STRATEGIES
STEPS_PER_EPOCH = SIZE // BATCH


def test_smoke_every_strategy_has_a_yaml():
    assert {"ew", "rlw", "dwa", "gradnorm", "uw", "famo"} <= set(NAMES)
    assert sum(1 for n in NAMES if n in {"pcgrad", "cagrad", "imtl_g", "aligned_mtl"}) >= 2


def _check_trained(run, num_tasks):
    assert run.weights.shape == (EPOCHS * STEPS_PER_EPOCH, num_tasks)
    assert torch.isfinite(run.weights).all()
    assert all(torch.isfinite(p).all() for p in run.module.parameters())
    assert (run.full_losses() < 0.97 * run.initial_losses).all()  # every task learns


@pytest.mark.parametrize("name", NAMES)
def test_contract_trains_three_tasks(name, reference_fit):
    run = reference_fit(name)
    assert isinstance(run.module.weighting, Weighting)
    assert run.trainer.global_step == EPOCHS * STEPS_PER_EPOCH
    _check_trained(run, 3)


def test_module_runs_the_hooks_and_the_schedule(reference_fit):
    """What the module adds around ``backward``, seen from the strategies' state and the optimiser:
    the epoch-end hook gets each epoch's mean logged losses (DWA's weights from epoch 2 are
    ``T softmax(ratio / temperature)`` of them), the after-step hook runs every step (FAMO's logit
    steps) and the LR decays at the milestone."""
    dwa = reference_fit("dwa")
    means = dwa.losses.view(EPOCHS, STEPS_PER_EPOCH, 3).mean(1)
    weights = dwa.weights.view(EPOCHS, STEPS_PER_EPOCH, 3)
    torch.testing.assert_close(weights[:2], torch.ones(2, STEPS_PER_EPOCH, 3))
    for e in range(2, EPOCHS):
        expected = 3 * torch.softmax(means[e - 1] / means[e - 2] / dwa.module.weighting.temperature, 0)
        torch.testing.assert_close(weights[e], expected.expand(STEPS_PER_EPOCH, 3))
    assert not torch.allclose(weights[2], torch.ones(3))

    famo = reference_fit("famo")
    assert famo.module.weighting.logits.steps.item() == EPOCHS * STEPS_PER_EPOCH
    for run in (dwa, famo):
        (opt,) = run.trainer.optimizers
        assert opt.param_groups[0]["lr"] == pytest.approx(LR * GAMMA ** len(MILESTONES))


@pytest.mark.parametrize("name", NAMES)
def test_contract_trains_two_tasks(name, compose_strategy):
    _check_trained(fit(compose_strategy(name), 2), 2)


@pytest.mark.parametrize("name", NAMES)
def test_contract_resume_from_checkpoint(name, compose_strategy, reference_fit):
    """Resumed from the epoch-1 checkpoint (a fresh module, other seeds), a run continues with
    exactly the weights, and ends with exactly the state, of the uninterrupted run."""
    full = reference_fit(name)
    resumed = fit(compose_strategy(name, seed=1), seed=1, ckpt_path=full.checkpoints[1])
    assert resumed.trainer.global_step == full.trainer.global_step
    torch.testing.assert_close(resumed.weights, full.weights[2 * STEPS_PER_EPOCH :])
    full_state, state = full.state(), resumed.state()
    assert state.keys() == full_state.keys()
    for k in full_state:
        torch.testing.assert_close(state[k], full_state[k], msg=k)


class _PlainGradient:
    """Wraps a strategy's ``backward``: the gradient it leaves against the plain loss's, per step."""

    def __init__(self, module):
        self.module, self.inner = module, module.weighting.backward
        self.errors: list[float] = []
        module.weighting.backward = self

    def __call__(self, losses, ctx):
        params = [p for p in self.module.parameters() if p.requires_grad]
        expected = torch.autograd.grad(losses.sum(), params, retain_graph=True, allow_unused=True)
        weights = self.inner(losses, ctx)
        for p, g in zip(params, expected, strict=True):
            assert (p.grad is None) == (g is None)
            if g is not None:
                self.errors.append((p.grad - g).abs().max().item())
        return weights


@pytest.mark.parametrize("name", NAMES)
def test_contract_single_task_weight_one(name, compose_strategy):
    """One task: weight 1 and exactly the gradient of the plain loss, at every step of a fit."""
    checks = []

    class Wrap(L.Callback):
        def on_fit_start(self, trainer, pl_module):
            checks.append(_PlainGradient(pl_module))

    run = fit(compose_strategy(name), 1, callbacks=[Wrap()])
    torch.testing.assert_close(run.weights, torch.ones(EPOCHS * STEPS_PER_EPOCH, 1))
    (check,) = checks
    assert len(check.errors) >= EPOCHS * STEPS_PER_EPOCH
    assert max(check.errors) < 1e-6


@pytest.mark.parametrize("name", NAMES)
def test_contract_grad_scale_invariance(name, compose_strategy):
    """Lightning's AMP plugin with a loss scale of 2^10 changes neither the weights nor the network.

    Clipping is on (the toy fit's norms exceed it, see below): the module must clip unscaled gradients.
    """
    plain = fit(compose_strategy(name))
    scaled = fit(compose_strategy(name), plugins=[LossScale(2.0**10)])
    assert scaled.trainer.precision_plugin.scaler.get_scale() == 2.0**10  # no step skipped
    torch.testing.assert_close(scaled.weights, plain.weights, rtol=1e-4, atol=1e-5)
    a, b = scaled.state(), plain.state()
    for k in b:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5, msg=k)


def test_toy_clipping_is_active(compose_strategy, reference_fit):
    """The default toy fit clips (its gradient norms exceed the clip), so the tests above exercise it."""
    unclipped = fit(compose_strategy("ew"), grad_clip=None)
    assert not torch.allclose(unclipped.full_losses(), reference_fit("ew").full_losses())
