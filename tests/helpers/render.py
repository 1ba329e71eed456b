"""Render configurations the render, data and GPU tests share."""

from mtlpose.render.config import RenderConfig, ResolutionConf


def small_settings(out_dir, render_resolution=(96, 96), write_resolution=(48, 48), **kw) -> RenderConfig:
    """A dataset small enough to render in a second: 6 images, 96 px rendered, 48 px written."""
    base = dict(out_dir=out_dir, num_images=6, seed=3, spp=4, progress=False, contact_sheet=4)
    resolution = ResolutionConf(list(render_resolution), list(write_resolution))
    return RenderConfig(**{**base, **kw}, resolution=resolution)


def render_config(*overrides) -> dict:
    """``conf/render.yaml`` composed as ``mtlpose-render`` sees it, resolved to a plain dict."""
    from omegaconf import OmegaConf

    import mtlpose.render.cli  # noqa: F401  (the app module, as mtlpose-render imports it)
    from tests.helpers.configs import compose_config

    return OmegaConf.to_container(compose_config("render", overrides), resolve=True)
