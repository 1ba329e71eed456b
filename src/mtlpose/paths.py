"""Where the project lives: the repository, its config folder, and the ``mtlpose.*`` resolvers.

The root is computed here once. Configs read it as ``${mtlpose.root:}`` (registered on import of
``mtlpose``), so no environment variable carries it; ``paths.root=...`` on the command line moves
data and outputs elsewhere.
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

__all__ = ["CONF", "ROOT"]

ROOT = Path(__file__).resolve().parents[2]  # src/mtlpose/paths.py -> the repository (editable install)
CONF = ROOT / "conf"

OmegaConf.register_new_resolver("mtlpose.root", lambda: str(ROOT), replace=True)
# the run-name suffix of a check cell that stops early (cfg.stop_after set): ph-ew-s0-early
OmegaConf.register_new_resolver(
    "mtlpose.early", lambda share: "" if share is None else "-early", replace=True
)  # noqa: E501
