"""``mtlpose-render``: the Hydra app that renders a dataset (config ``conf/render.yaml``).

Examples::

    mtlpose-render out_dir=/data/tango num_images=1000 seed=3
    mtlpose-render preset=quick                     # 480 images at 256 px into data/quick
    mtlpose-render -m shard=0,1 num_shards=2 hydra/launcher=joblib    # two shards side by side
    mtlpose-render -m shard=0,1 num_shards=2 hydra/launcher=slurm     # ... as SLURM jobs
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from hydra_plugins import mtlpose_submitit_launcher
from mtlpose.paths import ROOT
from mtlpose.render.config import RenderConfigError, settings_from_config
from mtlpose.render.dataset import render_dataset
from mtlpose.render.variant import VariantError

REPO = ROOT  # the repository (mtlpose.paths); configs read it as ${mtlpose.root:}
mtlpose_submitit_launcher.register()  # hydra/launcher=slurm


def run(cfg: DictConfig) -> None:
    """Render the dataset described by a composed ``render.yaml`` config.

    Raises:
        RenderConfigError: an option that cannot work (the message names it).
    """
    settings = settings_from_config(OmegaConf.to_container(cfg, resolve=True))
    render_dataset(settings, merge_only=bool(cfg.get("merge_only", False)))


@hydra.main(config_path=str(REPO / "conf"), config_name="render", version_base="1.3")
def _app(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except (RenderConfigError, VariantError) as e:
        print(f"mtlpose-render: error: {e}", file=sys.stderr)
        sys.exit(2)


def main() -> None:
    _app()


if __name__ == "__main__":
    main()
