"""Every conf/task/*.yaml: finite loss whose gradients reach the backbone, per-image metrics, and
values: the head output that minimises the loss decodes to the labels (the loss is lowest at the
ground truth, decoding inverts what the targets encode)."""

import pytest
import torch
from omegaconf import OmegaConf
from torch.utils._pytree import tree_map

from mtlpose.data.datamodule import SpacecraftDataModule
from mtlpose.model.network import build_network
from mtlpose.paths import CONF, task_config
from mtlpose.tasks.base import Task
from mtlpose.training.module import load_tasks

TASK_DIR = CONF / "task"
TASK_FILES = sorted(TASK_DIR.glob("*.yaml"))


@pytest.fixture(scope="module")
def batch_and_info(toy_root):
    dm = SpacecraftDataModule(
        root=toy_root, image_size=64, batch_size=2, num_workers=0, pin_memory=False, augment=None
    )
    info = dm.info()
    tasks = load_tasks([f.stem for f in TASK_FILES])
    for t in tasks:
        t.setup(info)
    dm.set_tasks(tasks)
    dm.setup("fit")
    return next(iter(dm.train_dataloader())), info


@pytest.mark.parametrize("path", TASK_FILES, ids=lambda p: p.stem)
def test_contract(path, batch_and_info):
    batch, info = batch_and_info
    (task,) = load_tasks([path.stem])
    assert isinstance(task, Task) and len(task.code) == 1
    task.setup(info)
    net = build_network(
        [task], backbone={"name": "test_efficientnet", "pretrained": False}, neck={"width": 16, "depth": 1}
    )
    out = net(batch["image"])
    loss = task.loss(out[task.name], batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    grads = [p.grad for p in net.backbone.parameters() if p.grad is not None]
    assert grads and any(g.abs().sum() > 0 for g in grads)
    net.eval()
    with torch.no_grad():
        out = net(batch["image"])
    dec = task.decode(out[task.name], batch)
    per_image = task.metrics(dec, batch)
    assert all(v.shape == (2,) for v in per_image.values())
    assert all(isinstance(v, float) for v in task.summarize(per_image).values())


def _fit_outputs(task, pred, batch, steps=400):
    """Minimise the task's loss over its head output itself (no network): returns the minimiser."""
    leaves = []

    def free(t):
        leaves.append(t.detach().clone().requires_grad_(True))
        return leaves[-1]

    pred = tree_map(free, pred)
    opt = torch.optim.Adam(leaves, lr=0.05)
    first = None
    for _ in range(steps):
        opt.zero_grad()
        loss = task.loss(pred, batch)
        first = float(loss.detach()) if first is None else first
        loss.backward()
        opt.step()
    return tree_map(lambda t: t.detach(), pred), first, float(task.loss(pred, batch).detach())


@pytest.mark.parametrize("path", TASK_FILES, ids=lambda p: p.stem)
def test_value_loss_minimiser_decodes_to_the_labels(path, batch_and_info):
    batch, info = batch_and_info
    (task,) = load_tasks([path.stem])
    task.setup(info)
    net = build_network(
        [task], backbone={"name": "test_efficientnet", "pretrained": False}, neck={"width": 16, "depth": 1}
    )
    with torch.no_grad():
        start = net.eval()(batch["image"])[task.name]
    before = task.summarize(task.metrics(task.decode(start, batch), batch))[task.headline]
    pred, first, last = _fit_outputs(task, start, batch)
    assert last < 0.2 * first  # the loss falls towards its minimum
    after = task.summarize(task.metrics(task.decode(pred, batch), batch))[task.headline]
    if task.higher_is_better:
        assert after > 0.9 and after > before, (before, after)
    else:
        assert after < 0.05 and after < before, (before, after)  # SPEED of the decoded pose


def test_anchors_come_from_their_one_definition(batch_and_info):
    """P and B take their anchors and assignment from conf/task/anchors/ (neither yaml spells them),
    so both build the same grid."""
    _, info = batch_and_info
    shared = OmegaConf.load(TASK_DIR / "anchors" / "efficientdet.yaml")
    for name in ("pose", "bbox"):
        assert not set(shared) & set(OmegaConf.load(TASK_DIR / f"{name}.yaml")), name
        assert OmegaConf.masked_copy(task_config(name), list(shared)) == shared, name
    pose, bbox = load_tasks(["pose", "bbox"])
    for t in (pose, bbox):
        t.setup(info)
    assert torch.equal(pose.grid.boxes, bbox.grid.boxes) and torch.equal(pose.grid.strides, bbox.grid.strides)
    assert (pose.pos_iou, pose.neg_iou, pose.match_best) == (bbox.pos_iou, bbox.neg_iou, bbox.match_best)
