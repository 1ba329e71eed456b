import pytest

from mtlpose.data.toy import write_toy_dataset


@pytest.fixture(scope="session")
def toy_root(tmp_path_factory):
    """A small generated dataset (16 / 8 / 8 images, 128 px, with masks and label extras)."""
    return write_toy_dataset(tmp_path_factory.mktemp("toy") / "ds")
