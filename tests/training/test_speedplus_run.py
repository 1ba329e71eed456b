"""A run on a SPEED+ folder (``data=speedplus``): trains on synthetic/, tests on each domain."""

import csv
import json

import mlflow
import pytest

from mtlpose.training.train import train
from tests.helpers.overrides import TINY_MODEL
from tests.helpers.speedplus import speedplus_keypoints
from tests.helpers.stores import empty_store


@pytest.mark.slow
def test_speedplus_run_logs_every_domain(speedplus_root, tmp_path, make_cfg):
    out, db = tmp_path / "run", tmp_path / "mlflow.db"
    cfg = make_cfg(
        [
            "data=speedplus",
            "experiment=quick",
            *TINY_MODEL,
            f"data.root={speedplus_root}",
            f"data.keypoints_path={speedplus_keypoints(speedplus_root)}",
            "image_size=[96,64]",  # SPEED+'s aspect, not square
            f"paths.output_dir={out}",
            f"tracking.uri={empty_store(db)}",
            "tasks=ph",
            "trainer.max_epochs=1",
            "trainer.check_val_every_n_epoch=1",  # the quick profile validates every third epoch
            "trainer.limit_train_batches=2",
            "data.batch_size=4",
            "eval_untrained=true",
        ]
    )
    metrics = train(cfg)
    for domain in ("lightbox", "sunlamp"):
        for code in ("P", "H"):
            assert f"test/{domain}/{code}/speed_median" in metrics
    assert not any(k.startswith(("test/P/", "test/H/")) for k in metrics)  # no unnamed test set
    run = mlflow.MlflowClient(f"sqlite:///{db}").get_run((out / "mlflow_run_id.txt").read_text())
    assert run.data.tags["test_domains"] == "lightbox,sunlamp"
    for key in (
        "prior/lightbox/speed_median",
        "prior/sunlamp/speed_median",
        "untrained/sunlamp/H/speed_median",
        "val/H/speed_median",
    ):
        assert key in run.data.metrics, key
    rows = list(csv.DictReader((out / "test_per_image.csv").open()))
    assert [r["domain"] for r in rows] == ["lightbox"] * 6 + ["sunlamp"] * 6
    assert rows[0]["filename"].endswith(".jpg") and "H/speed" in rows[0]
    assert json.loads((out / "metrics.json").read_text()) == pytest.approx(metrics)
