"""Data parallel: two ranks on half batches end where one process on the whole batch ends.

Two real processes run every strategy of ``conf/weighting/`` through ``MTLModule`` with Lightning's
``ddp`` strategy on the CPU (gloo; the same ``DDPStrategy`` as a run's ``ddp_spawn``, launched by
the test so that one start serves all strategies), each loading its half of every batch through the
distributed sampler Lightning inserts; DDP's reducer averages the gradients, the strategies' own
per-task passes average themselves. Because every strategy averages what it derives from losses and
gradients over the ranks, both ranks must hold the same weights, strategy state and parameters as a
single process on the full batch; without the averaging, GradNorm, DWA, FAMO and the gradient
methods would see per-rank values and drift."""

from __future__ import annotations

import pytest
import torch
import torch.multiprocessing as mp

from mtlpose.parallel import all_mean, world_size
from tests.helpers.processes import free_ports
from tests.weighting.toy import STRATEGIES, ddp_worker

WORLD = 2


@pytest.fixture(scope="module")
def ranks(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp")
    mp.spawn(ddp_worker, args=(WORLD, free_ports(1)[0], STRATEGIES, str(out)), nprocs=WORLD, join=True)
    return [torch.load(out / f"rank{r}.pt", weights_only=True) for r in range(WORLD)]


def test_all_mean_is_identity_in_one_process():
    x = torch.tensor([1.0, 2.0])
    assert world_size() == 1 and torch.equal(all_mean(x), x)


@pytest.mark.slow
def test_each_rank_sees_half_of_every_batch(ranks, reference_fit):
    single = reference_fit("ew").indices
    for name in STRATEGIES:
        per_rank = [got[name]["indices"] for got in ranks]
        assert all(len(steps) == len(single) for steps in per_rank)
        for step, whole in enumerate(single):
            halves = [steps[step] for steps in per_rank]
            assert all(len(h) == len(whole) // WORLD for h in halves)
            assert sorted(torch.cat(halves).tolist()) == sorted(whole.tolist())


@pytest.mark.slow
@pytest.mark.parametrize("name", STRATEGIES)
def test_two_ranks_match_one_process(ranks, reference_fit, name):
    single = reference_fit(name)
    expected = single.state()
    for r, got in enumerate(ranks):
        got = got[name]
        torch.testing.assert_close(got["weights"], single.weights, atol=1e-5, rtol=1e-4, msg=f"rank {r}")
        assert got["state"].keys() == expected.keys()
        for k in expected:
            a, b = got["state"][k], expected[k]
            if not a.is_floating_point():
                assert torch.equal(a, b), f"rank {r} {k}"
                continue
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4, msg=f"rank {r} {k}")
