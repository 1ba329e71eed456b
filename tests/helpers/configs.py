"""Config helpers shared by the tests: the real config composer (the one place tests compose
``conf/``) and a config group's options as a sweep's ``glob(*)`` lists them."""

from __future__ import annotations

from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict

from mtlpose.paths import compose, hydra_on_conf


def compose_config(name: str | None, overrides=(), *, hydra: bool = False):
    """``conf/<name>.yaml`` composed as its entry point would: ``${hydra:...}`` values resolve as in a
    run (the Hydra config is installed, then dropped from the returned config). ``hydra``: the config
    with its ``hydra`` node instead, not installed (what a job's start sets is the caller's). With
    ``name`` None, only what the overrides add (``+weighting=ew``)."""
    GlobalHydra.instance().clear()
    cfg = compose(name, overrides, hydra=True)
    if hydra:
        return cfg
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


def group_options(group: str, overrides=()) -> list[str]:
    """The options of a config group of ``train``, as a sweep's ``glob(*)`` lists them."""
    GlobalHydra.instance().clear()
    with hydra_on_conf() as gh:
        return gh.config_loader().get_group_options(group, config_name="train", overrides=list(overrides))
