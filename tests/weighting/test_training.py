"""Every ``conf/weighting/*.yaml`` trains through the real training module (manual optimisation,
per-task backward passes, the after-step forward) and logs finite weights."""

import math

import mlflow
import pytest

from mtlpose.training.train import train
from tests.weighting.toy import STRATEGIES as NAMES


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_smoke_trains_in_the_module(name, train_config):
    cfg = train_config(f"weighting={name}", "trainer.max_epochs=1", "data.batch_size=8")
    metrics = train(cfg)
    assert all(math.isfinite(metrics[f"test/{c}/speed_median"]) for c in ("P", "H"))
    client = mlflow.MlflowClient(cfg.tracking.uri)
    (run,) = client.search_runs([client.get_experiment_by_name(cfg.tracking.experiment_name).experiment_id])
    for code in ("P", "H"):
        hist = client.get_metric_history(run.info.run_id, f"weight/{code}")
        assert len(hist) == 2 and all(math.isfinite(m.value) for m in hist)
