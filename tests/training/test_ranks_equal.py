"""Many ranks train what one process trains, for every task configuration and strategy.

Two real gloo ranks run Lightning's ``ddp`` strategy as SLURM's tasks do (processes started outside
Lightning, one per device), each on its half of every global batch; one process trains the same
cases on the whole batch (:mod:`tests.helpers.ddp` says what is held fixed so that the two must
agree). Every task configuration of ``conf/tasks/`` trains with EW, and every strategy of
``conf/weighting/`` on PH and PHBS. This is what catches a head whose parameters no loss reaches
(DDP's reducer fails the step), a loss normalised by a count of this rank's images only (P's and B's
positive anchors), and a strategy that derives its weights from one rank's losses or gradients.

Tolerance: after three SGD steps each parameter must lie within 1e-4 of its update (the change one
process made, at most) plus 1e-6 absolute: float32 sums in another order differ by ~1e-7 relative,
a rank-local normaliser or per-rank weights by percents of the update. A strategy's state (FAMO's
logits, DWA's and GradNorm's loss history, ...) must lie within 1e-3 of its magnitude: it is made
from the losses' logs and ratios, where the losses' rounding (~1e-7) is divided by a step's change of
a loss (~1e-3 of it on three steps), while one rank's losses differ from the batch's by percents.
"""

from __future__ import annotations

import pytest
import torch
import torch.multiprocessing as mp

from tests.helpers import ddp
from tests.helpers.processes import free_ports

WORLD = 2


def _mismatch(one: dict, many: dict) -> str:
    """'' when every parameter and strategy state of ``many`` matches ``one`` within the tolerance."""
    bad = []
    for name, value in one.items():
        if name.startswith("initial/") or not value.is_floating_point() or name not in many:
            continue
        other = many[name]
        start = one.get(f"initial/{name}")
        if start is not None:  # a parameter: against its update
            scale, rel = (value - start).abs().max().item(), 1e-4
        else:  # a strategy's or a batch norm's state: against its magnitude
            scale, rel = value.abs().max().item(), 1e-3
        err = (other - value).abs().max().item()
        if not err <= rel * scale + 1e-6:
            bad.append(f"{name}: differs by {err:.2e}, against {scale:.2e}")
    return "; ".join(bad[:3]) + (f" (+{len(bad) - 3} more)" if len(bad) > 3 else "")


@pytest.mark.slow
def test_two_ranks_train_what_one_process_trains(toy_root, tmp_path):
    mp.spawn(
        ddp.worker,
        args=(WORLD, free_ports(1)[0], str(toy_root), ddp.CASES, str(tmp_path)),
        nprocs=WORLD,
        join=True,
    )
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(WORLD)]
    failures = []
    for tasks, weighting in ddp.CASES:
        key = f"{tasks}-{weighting}"
        one = ddp.fit(toy_root, tasks, weighting, devices=1)
        for r, states in enumerate(ranks):
            why = _mismatch(one, states[key])
            if why:
                failures.append(f"{key} rank {r}: {why}")
        moved = [n for n in one if n.startswith("initial/") and not torch.equal(one[n], one[n[8:]])]
        if not moved:
            failures.append(f"{key}: no parameter moved in one process")
    assert not failures, "\n".join(failures)
    assert len(ddp.CASES) == len(ddp.TASKS) + 2 * (len(ddp.WEIGHTINGS) - 1) and len(ddp.TASKS) == 12
