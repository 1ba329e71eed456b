"""Lightning DDP (``ddp_spawn``, two CPU ranks, gloo): a run trains, syncs and scores the whole test set.

The per-task passes of a gradient method (PCGrad) bypass DDP's reducer and average themselves; the
test metrics are gathered from both ranks' shards, each image once, so they equal the medians of
the per-image CSV (the 8 test images, none twice).
"""

import csv

import mlflow
import numpy as np
import pytest

from mtlpose.data.format import read_split
from mtlpose.training.train import train
from tests.helpers.overrides import train_overrides as overrides


@pytest.mark.slow
def test_ddp_spawn_two_ranks(toy_root, tmp_path, make_cfg):
    out, db = tmp_path / "run", tmp_path / "mlflow.db"
    extra = (
        "tasks=ph",
        "weighting=pcgrad",
        "trainer.strategy=ddp_spawn",
        "trainer.devices=2",
        "trainer.accelerator=cpu",
        "trainer.limit_train_batches=1.0",  # every batch: the steps of an epoch are the global batch's
    )
    metrics = train(make_cfg(overrides(toy_root, out, db, *extra)))
    rows = list(csv.DictReader((out / "test_per_image.csv").open()))
    assert sorted(r["filename"] for r in rows) == sorted({r["filename"] for r in rows}) and len(rows) == 8
    for code in ("P", "H"):
        speeds = np.array([float(r[f"{code}/speed"]) for r in rows])
        assert metrics[f"test/{code}/speed_median"] == pytest.approx(np.median(speeds))
    run = mlflow.MlflowClient(f"sqlite:///{db}").get_run((out / "mlflow_run_id.txt").read_text())
    assert run.info.status == "FINISHED" and "weight/P" in run.data.metrics
    # data.batch_size=4 is the global batch: 2 images a rank, one process's 16 / 4 steps an epoch
    assert run.data.metrics["train/steps"] == len(read_split(toy_root, "train")) // 4
    # synchronised batch norm is a GPU layer (torch refuses it on CPU ranks): the GPU tier runs it
    assert run.data.params["batch_per_rank"] == "2" and run.data.params["sync_batchnorm"] == "False"
