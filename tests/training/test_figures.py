import matplotlib.image as mpimg

from mtlpose.data.datamodule import SpacecraftDataModule
from mtlpose.training.figures import prediction_figure
from mtlpose.training.module import MTLModule, build_tasks
from mtlpose.weighting.ew import EW


def test_smoke_figure_phbs(toy_root, make_cfg, tmp_path):
    cfg = make_cfg(
        [
            "tasks=phbs",
            "model.backbone.name=test_efficientnet",
            "model.neck.width=16",
            "model.neck.depth=1",
            "image_size=64",
        ]
    )
    dm = SpacecraftDataModule(
        root=toy_root, image_size=64, batch_size=2, num_workers=0, pin_memory=False, augment=None
    )
    info = dm.info()
    tasks = build_tasks(cfg.tasks)
    for t in tasks:
        t.setup(info)
    dm.set_tasks(tasks)
    from mtlpose.model.network import build_network

    net = build_network(
        tasks, backbone={"name": "test_efficientnet", "pretrained": False}, neck={"width": 16, "depth": 1}
    )
    module = MTLModule(
        net=net,
        tasks=tasks,
        weighting=EW(),
        lr=1e-3,
        weight_decay=0.0,
        milestones=[0.5],
        gamma=0.1,
        max_epochs=1,
        grad_clip=1.0,
    )
    dm.setup("test")
    path = prediction_figure(module, next(iter(dm.test_dataloader())), tmp_path / "fig.png")
    img = mpimg.imread(path)
    assert img.shape[0] > 100 and img.shape[1] > 5 * 100  # input + P, H, B, S panels side by side
