import pytest

from mtlpose.data.toy import write_toy_dataset


@pytest.fixture(scope="session")
def toy_root(tmp_path_factory):
    """A small generated dataset (16 / 8 / 8 images, 128 px, with masks and label extras)."""
    return write_toy_dataset(tmp_path_factory.mktemp("toy") / "ds")


from pathlib import Path  # noqa: E402

from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.core.global_hydra import GlobalHydra  # noqa: E402
from hydra.core.hydra_config import HydraConfig  # noqa: E402
from omegaconf import open_dict  # noqa: E402

CONF = Path(__file__).resolve().parents[2] / "conf"


@pytest.fixture
def make_cfg():
    """Compose the real ``train`` config with overrides (as ``mtlpose-train`` would), hydra node removed."""

    def _make(overrides):
        GlobalHydra.instance().clear()
        with initialize_config_dir(str(CONF), version_base="1.3"):
            cfg = compose("train", overrides=list(overrides), return_hydra_config=True)
        HydraConfig.instance().set_config(cfg)
        with open_dict(cfg):
            del cfg["hydra"]
        return cfg

    yield _make
    GlobalHydra.instance().clear()
