"""Fixtures every test folder shares: the generated toy dataset and the real config composer."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict

from mtlpose.data.toy import write_toy_dataset
from mtlpose.paths import CONF


@pytest.fixture(scope="session")
def toy_root(tmp_path_factory):
    """A small generated dataset (16 / 8 / 8 images, 128 px, with masks and label extras)."""
    return write_toy_dataset(tmp_path_factory.mktemp("toy") / "ds")


def compose_config(name: str, overrides=(), conf_dir=CONF):
    """Compose ``conf/<name>.yaml`` as its entry point would (``${hydra:...}`` values resolve as in a
    run: the Hydra config is installed, then dropped from the returned config)."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(str(conf_dir), version_base="1.3"):
        cfg = compose(name, overrides=list(overrides), return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


@pytest.fixture
def make_cfg():
    """``make_cfg(overrides)`` -> the composed ``train`` config, as ``mtlpose-train`` would see it."""
    yield lambda overrides: compose_config("train", overrides)
    GlobalHydra.instance().clear()
