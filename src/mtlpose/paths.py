"""Where the project lives: the repository, its config folder, the ``mtlpose.*`` resolvers, and
the composition of one of its configs outside an entry point.

The root is computed here once. Configs read it as ``${mtlpose.root:}`` (registered on import of
``mtlpose``), so no environment variable carries it; ``paths.root=...`` on the command line moves
data and outputs elsewhere.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from omegaconf import DictConfig, OmegaConf

if TYPE_CHECKING:
    from hydra.core.global_hydra import GlobalHydra

__all__ = ["CONF", "ROOT", "compose", "hydra_on_conf", "task_config"]

ROOT = Path(__file__).resolve().parents[2]  # src/mtlpose/paths.py -> the repository (editable install)
CONF = ROOT / "conf"

OmegaConf.register_new_resolver("mtlpose.root", lambda: str(ROOT), replace=True)
# the run-name suffix of a check cell that stops early (cfg.stop_after set): 0.34 -> ph-ew-s0-stop34
OmegaConf.register_new_resolver(
    "mtlpose.early",
    lambda share: "" if share is None else f"-stop{round(float(share) * 100)}",
    replace=True,
)


def _fixed_suffix(weights, of) -> str:
    """The run-name suffix of a fixed-weight cell (weighting=static): the weights other than 1
    (``-H0.25``), or a held-fixed twin's strategy (``-of-rlw``); "" for every other strategy."""
    if of is not None:
        return f"-of-{of}"
    return "".join(f"-{code}{float(w):g}" for code, w in (weights or {}).items() if float(w) != 1.0)


OmegaConf.register_new_resolver("mtlpose.fixed", _fixed_suffix, replace=True)


@contextlib.contextmanager
def hydra_on_conf() -> Iterator[GlobalHydra]:
    """Hydra's global state for the compose API: the running app's (its config search path, e.g.
    in a sweep's callback), or else one initialised on :data:`CONF` for the block."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        yield GlobalHydra.instance()
        return
    with initialize_config_dir(str(CONF), version_base="1.3"):
        yield GlobalHydra.instance()


def compose(name: str | None, overrides: Sequence[str] = (), *, hydra: bool = False) -> DictConfig:
    """``conf/<name>.yaml`` as Hydra composes it (defaults lists applied, interpolations unresolved);
    ``hydra`` keeps the ``hydra`` node."""
    from hydra import compose as hydra_compose

    with hydra_on_conf():
        return hydra_compose(name, overrides=list(overrides), return_hydra_config=hydra)


def task_config(name: str) -> DictConfig:
    """``conf/task/<name>.yaml`` composed, with what it shares with other tasks (P's and B's anchors),
    as a plain config of its own (as ``OmegaConf.load`` of a file without a defaults list gives)."""
    return OmegaConf.create(OmegaConf.to_container(compose(f"task/{name}").task))
