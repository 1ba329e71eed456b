import pytest

from tests.helpers.render import small_settings


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    from mtlpose.render.dataset import render_dataset

    root = tmp_path_factory.mktemp("small")
    render_dataset(small_settings(root))
    return root
