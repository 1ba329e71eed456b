"""The shared tracking server of docs/clusters.md on PostgreSQL (basic authentication, run store and
users in the database): cells side by side log every step through it with a user's credentials."""

import time

import pytest

from mtlpose import runs
from mtlpose.data.format import read_split
from mtlpose.record import tracking
from mtlpose.record.store import client_for, experiment_id
from tests.helpers.sweeps import TINY, launch

CELLS = 4


@pytest.mark.integration
@pytest.mark.slow
def test_cells_side_by_side_log_every_step_through_the_shared_server(shared_server, toy_root, tmp_path):
    """Four jobs at once (``local_parallel``, four processes: twice the test machine's cores), each
    logging its losses and weights at every step as a user of the server
    (``MLFLOW_TRACKING_USERNAME`` / ``_PASSWORD``): every cell FINISHED, and every step of every
    per-step metric of every cell is in its history, once."""
    steps = len(read_split(toy_root, "train")) // 4  # an epoch of the whole train split, batch 4
    t0 = time.time()
    out = launch(
        tmp_path / "four",
        shared_server.uri,
        "tasks=pbs,ph",
        "weighting=ew,rlw",
        f"data.root={toy_root}",
        "tracking.experiment_name=shared-four",
        "hydra/launcher=local_parallel",
        f"hydra.launcher.n_jobs={CELLS}",
        extra=[
            *(o for o in TINY if "limit_train_batches" not in o and "max_epochs" not in o),
            "trainer.max_epochs=1",
            "++trainer.limit_train_batches=1.0",
        ],  # fmt: skip
        env=shared_server.env(),
    )
    wall = time.time() - t0
    assert f"{CELLS} jobs, {CELLS} at a time" in out and f"{CELLS} cells, 0 failed" in out, out[-3000:]
    client = client_for(shared_server.uri)  # as the same user (the test's environment: below)
    exp_id = experiment_id(client, "shared-four")
    parent = tracking.find_parent(client, exp_id, "four")
    cells = tracking.children(client, exp_id, parent)
    assert client.get_run(parent).info.status == "FINISHED"
    assert sorted(r.info.run_name for r in cells) == sorted(
        f"{t}-{w}-s0" for t in ("pbs", "ph") for w in ("ew", "rlw")
    )
    points = 0
    for r in cells:
        assert r.info.status == "FINISHED", (r.info.run_name, r.data.tags.get(runs.ERROR))
        assert r.data.metrics[runs.STEPS] == steps
        codes = r.data.tags["tasks"].upper()
        weights = [runs.weight_key(c, False) for c in codes]
        keys = ["train/loss", *(f"train/loss_{c}" for c in codes), *weights]
        for key in keys:
            history = client.get_metric_history(r.info.run_id, key)
            assert sorted(m.step for m in history) == list(range(steps)), (r.info.run_name, key)
            points += len(history)
    # ph: 5 per-step metrics (the loss, each task's loss and weight); pbs: 7; two strategies
    assert points == 2 * (5 + 7) * steps, points
    print(f"{CELLS} cells side by side: {points} step metrics through the server, sweep {wall:.0f} s")


@pytest.fixture(autouse=True)
def _as_the_sweep_user(shared_server, monkeypatch):
    """This process reads the runs back as the sweep's user."""
    for k, v in shared_server.env().items():
        monkeypatch.setenv(k, v)
