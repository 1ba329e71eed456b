import pytest

from mtlpose.render.config import RenderConfig, ResolutionConf


def small_settings(out_dir, render_resolution=(96, 96), write_resolution=(48, 48), **kw) -> RenderConfig:
    """A dataset small enough to render in a second: 6 images, 96 px rendered, 48 px written."""
    base = dict(out_dir=out_dir, num_images=6, seed=3, spp=4, progress=False, contact_sheet=4)
    resolution = ResolutionConf(list(render_resolution), list(write_resolution))
    return RenderConfig(**{**base, **kw}, resolution=resolution)


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    from mtlpose.render.dataset import render_dataset

    root = tmp_path_factory.mktemp("small")
    render_dataset(small_settings(root))
    return root
