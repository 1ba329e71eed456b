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


@pytest.fixture(scope="session")
def speedplus_root(tmp_path_factory):
    """A SPEED+-layout copy of 40 of our renders (192 x 120, SPEED+'s lens, grayscale JPEG), see
    :mod:`tests.speedplus`; the keypoints stay out of the folder, as in SPEED+
    (:func:`speedplus_keypoints`)."""
    from mtlpose.render.dataset import render_dataset
    from tests.render.conftest import small_settings
    from tests.speedplus import write_speedplus_copy

    src = tmp_path_factory.mktemp("renders")
    render_dataset(
        small_settings(src, num_images=40, render_resolution=(192, 120), write_resolution=(192, 120))
    )
    root = write_speedplus_copy(src, tmp_path_factory.mktemp("speedplus") / "speedplus")
    (root.parent / "keypoints.json").write_text((src / "keypoints.json").read_text())
    return root


def speedplus_keypoints(root):
    """The renders' own 18 keypoints, kept beside the SPEED+ copy (pass as data.keypoints_path)."""
    return root.parent / "keypoints.json"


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
