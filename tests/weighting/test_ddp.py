"""Data parallel: two ranks on half batches end where one process on the whole batch ends.

Two real processes (gloo on the CPU) run every strategy of ``conf/weighting/`` on :class:`ToyNet`,
each on its half of every batch, gradients averaged as DDP's reducer does. Because every strategy
averages what it derives from losses and gradients over the ranks, both ranks must hold the same
weights, strategy state and parameters as a single process on the full batch; without the
averaging, GradNorm, DWA, FAMO and the gradient methods would see per-rank values and drift.
"""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from mtlpose.weighting.base import all_mean, world_size
from tests.weighting.conftest import CONF_DIR, ToyRun, _compose_strategy

STRATEGIES = sorted(p.stem for p in (CONF_DIR / "weighting").glob("*.yaml"))
TASKS, EPOCHS, STEPS = 3, 3, 2  # three epochs: DWA's weights move from epoch 2 on


def _train(name: str, rank: int = 0, world: int = 1) -> dict:
    run = ToyRun(_compose_strategy(name), TASKS, rank=rank, world=world)
    for _ in range(EPOCHS):
        run.train_epoch(STEPS)
    return {
        "weights": torch.stack(run.weights),
        "params": {k: v.detach().clone() for k, v in run.model.state_dict().items()},
        "state": {k: v.detach().clone() for k, v in run.strategy.state_dict().items() if torch.is_tensor(v)},
    }


def _worker(rank: int, world: int, port: int, out: str) -> None:
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        torch.save({name: _train(name, rank, world) for name in STRATEGIES}, Path(out) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ranks(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp")
    torch.set_num_threads(1)
    mp.spawn(_worker, args=(2, _free_port(), str(out)), nprocs=2, join=True)
    return [torch.load(out / f"rank{r}.pt", weights_only=True) for r in range(2)]


def test_all_mean_is_identity_in_one_process():
    x = torch.tensor([1.0, 2.0])
    assert world_size() == 1 and torch.equal(all_mean(x), x)


@pytest.mark.slow
@pytest.mark.parametrize("name", STRATEGIES)
def test_two_ranks_match_one_process(ranks, name):
    single = _train(name)
    for r, got in enumerate(ranks):
        got = got[name]
        torch.testing.assert_close(got["weights"], single["weights"], atol=1e-5, rtol=1e-4, msg=f"rank {r}")
        for key in ("params", "state"):
            assert got[key].keys() == single[key].keys()
            for k in single[key]:
                a, b = got[key][k].float(), single[key][k].float()
                torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4, msg=f"rank {r} {key} {k}")
