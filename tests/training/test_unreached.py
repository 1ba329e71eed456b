"""Parameters no loss reaches are not trained (:meth:`MultiTaskNet.freeze_unreached`), for every task
configuration: DDP's reducer waits for a gradient of every parameter that requires one and fails the
step of a configuration that leaves some without (H and S read only the finest level, so the last
BiFPN layer's bottom-up path feeds no head). Checked against the real losses of a training batch."""

import pytest
import torch

from mtlpose.paths import CONF
from mtlpose.training.train import build
from tests.helpers.configs import compose_config
from tests.helpers.overrides import TINY_MODEL

TASKS = sorted(p.stem for p in (CONF / "tasks").glob("*.yaml"))


@pytest.mark.parametrize("tasks", TASKS)
def test_every_trained_parameter_gets_a_gradient_from_the_losses(toy_root, tasks):
    cfg = compose_config(
        "train", [f"data.root={toy_root}", "experiment=quick", *TINY_MODEL, f"tasks={tasks}"]
    )
    module, dm = build(cfg)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    frozen = {n for n, p in module.net.named_parameters() if not p.requires_grad}
    last = len(module.net.neck.layers) - 1
    bottom_up = {
        n
        for n, _ in module.net.named_parameters()
        if n.startswith((f"neck.layers.{last}.down.", f"neck.layers.{last}.lateral_bu."))
    }
    # only the heads that read every level (P's and B's anchors) reach the bottom-up path
    assert frozen == (set() if set(tasks) & {"p", "b"} else bottom_up), sorted(frozen ^ bottom_up)[:5]

    for p in module.net.parameters():  # the real losses, every parameter asked
        p.requires_grad_(True)
    module.net.train()
    loss = module.losses(module.net(batch["image"]), batch).sum()
    names, params = zip(*module.net.named_parameters(), strict=True)
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    unreached = {n for n, g in zip(names, grads, strict=True) if g is None}
    assert unreached == frozen
