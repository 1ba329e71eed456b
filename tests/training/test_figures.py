"""The qualitative figure of a module the entry point builds: the input and every task's panels."""

import matplotlib.image as mpimg

from mtlpose.training.figures import prediction_figure
from mtlpose.training.train import build
from tests.helpers.overrides import TINY_MODEL


def test_smoke_figure_phbs(toy_root, make_cfg, tmp_path):
    module, dm = build(make_cfg(["tasks=phbs", f"data.root={toy_root}", *TINY_MODEL, "data.batch_size=2"]))
    dm.setup("test")
    path = prediction_figure(module, next(iter(dm.test_dataloader())), tmp_path / "fig.png")
    img = mpimg.imread(path)
    assert img.shape[0] > 100 and img.shape[1] > 5 * 100  # input + P, H, B, S panels side by side
