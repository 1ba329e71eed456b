"""Every strategy against an independent implementation, as training runs it.

A real toy fit (``MTLModule`` and ``lightning.Trainer``, the strategy composed from its yaml,
three tasks, four epochs of four steps, clipping on) records each step's parameters and batch and
the gradients the strategy wrote (read before the module clips them) with its logged weights. The
reference (:mod:`tests.weighting.reference`: LibMTL where it has the method, the authors' equations
in float64 otherwise) replays the same steps from the same parameters, keeping its own state, and
must write the same shared and head gradients and give the same weights at every step.
"""

from __future__ import annotations

import lightning as L
import pytest
import torch

from tests.weighting.reference import FLOAT64, REFERENCES, UWRef
from tests.weighting.toy import STRATEGIES, ToyNet, compose_strategy, fit, toy_tasks

T = 3
# EW and static (its defaults are EW) never act; DualProj changes the mean gradient only where it
# conflicts with a task's, which on the toy it never does (its action on conflicting gradients:
# tests/weighting/test_torchjd.py)
IDLE_ON_THE_TOY = {"ew", "static", "dualproj"}


class Recorder(L.Callback):
    """Per step: the parameters before it, its batch and epoch, the gradients before the clip."""

    def __init__(self) -> None:
        self.steps: list[dict] = []

    def on_train_batch_start(self, trainer, module, batch, batch_idx) -> None:
        self.steps.append({
            "params": {n: p.detach().clone() for n, p in module.named_parameters()},
            "batch": {k: v.clone() for k, v in batch.items()},
            "epoch": trainer.current_epoch,
        })  # fmt: skip

    def on_before_optimizer_step(self, trainer, module, optimizer) -> None:
        grads = {n: p.grad.detach().clone() for n, p in module.named_parameters() if p.grad is not None}
        self.steps[-1]["grads"] = grads


def _replay(name: str, rec: Recorder, logged: torch.Tensor):
    """Yields (step, reference gradients by parameter name, reference weights) for each step."""
    dtype = torch.float64 if name in FLOAT64 else torch.float32
    tasks = toy_tasks(T)
    net = ToyNet(tasks).to(dtype)
    ref = REFERENCES[name](net, T)
    epoch_losses: list[torch.Tensor] = []

    def load(params) -> None:
        with torch.no_grad():
            for n, p in net.named_parameters():
                p.copy_(params[f"net.{n}"])

    def losses_on(batch):
        x = {k: v.to(dtype) if v.is_floating_point() else v for k, v in batch.items()}
        out = net(x["image"])
        return [t.loss(out[t.name], x) for t in tasks]

    for i, step in enumerate(rec.steps):
        if epoch_losses and step["epoch"] != rec.steps[i - 1]["epoch"]:
            ref.epoch_end(torch.stack(epoch_losses).mean(0))
            epoch_losses = []
        load(step["params"])
        net.zero_grad(set_to_none=True)
        if isinstance(ref, UWRef):
            ref.set_log_var(step["params"]["weighting.log_var"])
        w = ref.step(lambda s=step: losses_on(s["batch"]), step["epoch"])
        grads = {f"net.{n}": p.grad for n, p in net.named_parameters()}
        if isinstance(ref, UWRef):
            grads["weighting.log_var"] = ref.method.loss_scale.grad
        with torch.no_grad():
            epoch_losses.append(torch.stack(losses_on(step["batch"])).double())
        yield i, grads, w
        if i + 1 < len(rec.steps):  # the losses after the optimiser step: the next step's parameters
            nxt = rec.steps[i + 1]["params"]

            def recompute(s=step, nxt=nxt):
                load(nxt)
                with torch.no_grad():
                    return torch.stack(losses_on(s["batch"]))

            ref.after_step(recompute)


@pytest.mark.slow
@pytest.mark.parametrize("name", STRATEGIES)
def test_strategy_matches_its_reference_through_training(name):
    if name not in REFERENCES:
        pytest.fail(
            f"conf/weighting/{name}.yaml has no reference implementation to be checked against: add an "
            f"independent one to REFERENCES in tests/weighting/reference.py under {name!r}, a Reference "
            f"subclass whose step(forward, epoch) writes the gradients and returns the weights (a "
            f"LibMTLReference naming LibMTL's method, as EWRef, or the paper's equations, as NashRef); "
            f"docs/extending.md, 'Adding a weighting strategy', step 4",
            pytrace=False,
        )
    rec = Recorder()
    run = fit(compose_strategy(name), T, callbacks=[rec])
    factor = REFERENCES[name].factor
    assert len(rec.steps) == 16 and all("grads" in s for s in rec.steps)
    compared = 0
    for i, grads, w in _replay(name, rec, run.weights):
        got = rec.steps[i]["grads"]
        for n, g in got.items():
            want = grads[n]
            assert want is not None, (name, i, n)
            scale = factor if n.startswith("net.trunk") else 1.0
            torch.testing.assert_close(
                g.double(),
                scale * want.double(),
                rtol=2e-4,
                atol=1e-6,
                msg=lambda m, i=i, n=n: f"{name} step {i} {n}: {m}",
            )
        if REFERENCES[name].weights_comparable:
            torch.testing.assert_close(
                run.weights[i].double(), factor * w.double(), rtol=2e-4, atol=1e-6,
                msg=lambda m, i=i: f"{name} step {i} weights: {m}",
            )  # fmt: skip
        compared += 1
    assert compared == 16
    if name not in IDLE_ON_THE_TOY:  # the strategy acted: its weights were not all equal at some step
        assert (run.weights.std(dim=1) > 1e-4).any()
