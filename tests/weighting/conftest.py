"""Fixtures of the strategy tests: a composed strategy, toy fits through the real training module,
and the generated dataset and composed config of short end-to-end runs."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict

from tests.weighting.toy import CONF_DIR, fit
from tests.weighting.toy import compose_strategy as _compose_strategy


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


@pytest.fixture(scope="session")
def toy_data(tmp_path_factory):
    """A small generated dataset (16 / 8 / 8 images, 128 px) for short end-to-end runs."""
    from mtlpose.data.toy import write_toy_dataset

    return write_toy_dataset(tmp_path_factory.mktemp("toy") / "ds")


@pytest.fixture
def train_config(toy_data, tmp_path):
    """Factory: ``train_config(*overrides, out=dir)`` -> the composed ``train`` config of a short run.

    The quick profile on the toy dataset, one-step logging, a sqlite MLflow store in ``tmp_path``.
    """

    def make(*overrides: str, out: Path | None = None):
        out = out or tmp_path / "run"
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
            cfg = compose(
                "train",
                return_hydra_config=True,
                overrides=[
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
                    f"data.root={toy_data}",
                    "data.cache_images=false",
                    "trainer.log_every_n_steps=1",
                    f"paths.output_dir={out}",
                    f"tracking.uri=sqlite:///{tmp_path}/mlflow.db",
                    "tracking.log_model=false",
                    *overrides,
                ],
            )
        # As a real run: ``${hydra:...}`` interpolations (run-dir and choice names) resolve.
        HydraConfig.instance().set_config(cfg)
        with open_dict(cfg):
            del cfg["hydra"]
        return cfg

    return make
