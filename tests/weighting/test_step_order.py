"""A strategy's step does not depend on the parameters' memory format or the optimiser's kernel.

Every strategy of ``conf/weighting/`` trains the real network one step (PHBS, the stem trainable and
channels_last, as the paper profile trains it) with fused AdamW (the default) and with foreach
AdamW, from the same weights on the same batch. The two kernels compute the same update from the
same gradients: only the arithmetic's order may differ. A gradient written in another memory order
than its parameter's (a flat slice viewed as the parameter's shape is NCHW-contiguous; a
channels_last weight is not) is read element by element in the parameter's order by the fused
kernel and in the gradient's by foreach: the step then moves weights by other weights' gradients,
off by up to twice the learning rate (Adam's first step is ~lr * sign(gradient)).

Tolerance: 1e-3 of the learning rate, which is far above float32's rounding of a step (~1e-7 of
it) and far below a misplaced step (~lr).
"""

from __future__ import annotations

import warnings

import lightning as L
import pytest
import torch

from mtlpose.paths import CONF
from mtlpose.training.train import build
from tests.helpers.configs import compose_config
from tests.helpers.overrides import TINY_MODEL
from tests.helpers.trainers import bare_trainer

WEIGHTINGS = sorted(p.stem for p in (CONF / "weighting").glob("*.yaml"))
LR = 5e-4


def _one_step(root, weighting: str, fused: bool) -> tuple[dict, dict]:
    cfg = compose_config(
        "train",
        [
            f"data.root={root}",
            "experiment=quick",
            *TINY_MODEL,
            "model.channels_last=true",
            "tasks=phbs",
            f"weighting={weighting}",
            "data.batch_size=4",
            "data.num_workers=0",
            f"model.optim.optimizer.fused={fused}",
            f"+model.optim.optimizer.foreach={not fused}",
            f"model.optim.lr={LR}",
        ],
    )
    L.seed_everything(0, verbose=False)
    module, dm = build(cfg)
    stem = module.net.backbone.body.conv_stem.weight
    assert stem.requires_grad and stem.is_contiguous(memory_format=torch.channels_last)
    before = {k: p.detach().clone() for k, p in module.net.named_parameters()}
    trainer = bare_trainer(accelerator="cpu", limit_train_batches=1)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        trainer.fit(module, datamodule=dm)
    fused_used = module.optimizers().optimizer.defaults["fused"]
    assert bool(fused_used) == fused, (weighting, fused_used)
    return before, {k: p.detach().clone() for k, p in module.net.named_parameters()}


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_fused_and_foreach_adamw_take_the_same_step(toy_root, weighting):
    start_fused, fused = _one_step(toy_root, weighting, fused=True)
    start_foreach, foreach = _one_step(toy_root, weighting, fused=False)
    assert all(torch.equal(start_fused[k], start_foreach[k]) for k in start_fused)
    stem = "backbone.body.conv_stem.weight"
    assert (fused[stem] - start_fused[stem]).abs().max() > 0.1 * LR  # the stem trained
    worst = max(fused, key=lambda k: (fused[k] - foreach[k]).abs().max().item())
    err = (fused[worst] - foreach[worst]).abs().max().item()
    assert err <= 1e-3 * LR, f"{weighting}: {worst} differs by {err:.2e} between fused and foreach AdamW"
