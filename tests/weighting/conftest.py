"""Fixtures of the strategy tests: a composed strategy, toy fits through the real training module,
and the generated dataset and composed config of short end-to-end runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers.configs import compose_config
from tests.helpers.stores import empty_store
from tests.weighting.toy import compose_strategy as _compose_strategy
from tests.weighting.toy import fit


@pytest.fixture
def compose_strategy():
    """Factory: ``compose_strategy(name, seed=0)`` -> the strategy of ``conf/weighting/<name>.yaml``."""
    return _compose_strategy


@pytest.fixture(scope="session")
def reference_fit(tmp_path_factory):
    """Factory: ``reference_fit(name)`` -> the default toy fit of ``conf/weighting/<name>.yaml``.

    Three tasks, the default schedule and clipping (:func:`tests.weighting.toy.fit`), a checkpoint
    saved at every epoch end; fitted once per session and shared by the tests that only read it.
    """
    cache = {}

    def get(name: str):
        if name not in cache:
            cache[name] = fit(_compose_strategy(name), checkpoint_dir=tmp_path_factory.mktemp(f"ref-{name}"))
        return cache[name]

    return get


@pytest.fixture
def train_config(toy_root, tmp_path):
    """Factory: ``train_config(*overrides, out=dir)`` -> the composed ``train`` config of a short run.

    The quick profile on the session's toy dataset, one-step logging, a sqlite MLflow store in
    ``tmp_path``; ``${hydra:...}`` values resolve as in a real run.
    """

    def make(*overrides: str, out: Path | None = None):
        out = out or tmp_path / "run"
        return compose_config(
            "train",
            [
                "experiment=quick",
                "tasks=ph",
                # a tiny backbone and the former quick schedule: these tests are about the strategies
                "model.backbone.name=test_efficientnet",
                "model.backbone.pretrained=false",
                "model.backbone.freeze=0",
                "trainer.max_epochs=2",
                "trainer.check_val_every_n_epoch=1",  # the quick profile validates every third epoch
                "data.batch_size=16",
                "model.optim.lr=1e-3",
                f"data.root={toy_root}",
                "data.cache_images=false",
                "trainer.log_every_n_steps=1",
                f"paths.output_dir={out}",
                f"tracking.uri={empty_store(tmp_path / 'mlflow.db')}",
                "tracking.log_model=false",
                *overrides,
            ],
        )

    return make
