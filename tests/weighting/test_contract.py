"""Contract of every ``conf/weighting/*.yaml``: composes, trains, round-trips its state, reduces to
weight 1 for a single task, and is invariant to the AMP loss scale."""

from pathlib import Path

import pytest
import torch

from mtlpose.weighting.base import StepContext, Weighting

NAMES = sorted(p.stem for p in (Path(__file__).resolve().parents[2] / "conf" / "weighting").glob("*.yaml"))


def test_smoke_every_strategy_has_a_yaml():
    assert {"ew", "rlw", "dwa", "gradnorm", "uw", "famo"} <= set(NAMES)
    assert sum(1 for n in NAMES if n in {"pcgrad", "cagrad", "imtl_g", "aligned_mtl"}) >= 2


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("num_tasks", [2, 3])
def test_contract_trains(name, num_tasks, compose_strategy, toy_run):
    strategy = compose_strategy(name)
    assert isinstance(strategy, Weighting)
    run = toy_run(strategy, num_tasks)
    start = run.model.losses(run.batch()).detach()
    for _ in range(3):
        run.train_epoch(steps=6)
    for w in run.weights:
        assert w.shape == (num_tasks,)
        assert torch.isfinite(w).all()
    assert all(torch.isfinite(p).all() for p in run.model.parameters())
    assert run.model.losses(run.batch()).sum() < start.sum()


@pytest.mark.parametrize("name", NAMES)
def test_contract_state_dict_round_trip(name, compose_strategy, toy_run):
    """A run restored from a checkpoint continues with exactly the weights of the uninterrupted run."""
    run = toy_run(compose_strategy(name), 3)
    run.train_epoch(steps=5)
    run.train_epoch(steps=5)
    blob = run.checkpoint()
    run.train_epoch(steps=5)
    run.train_epoch(steps=5)
    expected = torch.stack(run.weights[10:])

    resumed = toy_run(compose_strategy(name, seed=1), 3, seed=1)
    resumed.restore(blob)
    resumed.train_epoch(steps=5)
    resumed.train_epoch(steps=5)
    torch.testing.assert_close(torch.stack(resumed.weights), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_contract_single_task_weight_one(name, compose_strategy, toy_run):
    """One task: weight 1 and exactly the gradient of the plain loss."""
    strategy = compose_strategy(name)
    run = toy_run(strategy, 1)
    run.train_epoch(steps=3)
    run.train_epoch(steps=3)
    run.train_epoch(steps=3)
    for w in run.weights:
        torch.testing.assert_close(w, torch.ones(1))

    x = run.batch()
    run.opt.zero_grad(set_to_none=True)
    run.model.losses(x).sum().backward()
    expected = [p.grad.clone() for p in run.model.parameters()]
    run.opt.zero_grad(set_to_none=True)
    ctx = StepContext(
        backward=lambda loss, **kw: loss.backward(**kw),
        shared_params=run.model.shared,
        last_shared_params=run.model.last_shared,
    )
    strategy.backward(run.model.losses(x), ctx)
    for p, g in zip(run.model.parameters(), expected, strict=True):
        torch.testing.assert_close(p.grad, g)


@pytest.mark.parametrize("name", NAMES)
def test_contract_grad_scale_invariance(name, compose_strategy, toy_run):
    """A loss scale (AMP) applied by ``ctx.backward`` and divided out before the step changes nothing."""
    plain = toy_run(compose_strategy(name), 3)
    scaled = toy_run(compose_strategy(name), 3, grad_scale=1024.0)
    for run in (plain, scaled):
        run.train_epoch(steps=4)
        run.train_epoch(steps=4)
        run.train_epoch(steps=4)
    torch.testing.assert_close(torch.stack(scaled.weights), torch.stack(plain.weights), rtol=1e-4, atol=1e-5)
    for p, q in zip(scaled.model.parameters(), plain.model.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)
