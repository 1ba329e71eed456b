"""A new task is one Python file plus one yaml: built, trained, tracked and reported with no other edit.

The steps are those of the README's "Adding a task": write the class (a
:class:`~mtlpose.tasks.base.Task` subclass) in an importable module, write ``task/<name>.yaml`` with
its ``_target_`` and a task configuration ``tasks/<letters>.yaml`` naming it, in a config directory
on Hydra's search path, then run with ``tasks=<letters>``.
"""

import json
import textwrap

import pytest

from mtlpose.record.store import client_for
from mtlpose.sweep import report
from mtlpose.training.train import train
from tests.helpers.overrides import TINY_MODEL
from tests.helpers.stores import empty_store

TASK = '''
"""C: the target's centre in the image, regressed from the coarsest neck level."""

import numpy as np
import torch
from torch import nn

from mtlpose.tasks.base import Task


class _Head(nn.Module):
    def __init__(self, channels):
        super().__init__()
        self.fc = nn.Linear(channels, 2)

    def forward(self, feats):
        return self.fc(feats[-1].mean(dim=(2, 3)))


class CentroidTask(Task):
    code = "C"
    target_keys = ("centre",)
    headline = "err_px_median"

    def __init__(self, *, scale: float) -> None:
        super().__init__()
        self.scale = scale

    def build_targets(self, labels):
        x0, y0, x1, y1 = labels.box
        w, h = labels.size
        return {"centre": np.array([(x0 + x1) / (2 * w), (y0 + y1) / (2 * h)], np.float32)}

    def build_head(self, channels, strides):
        return _Head(channels)

    def loss(self, pred, batch):
        return self.scale * ((pred.float() - batch["centre"]) ** 2).mean()

    def decode(self, pred, batch):
        return {"centre": pred.detach().float() * torch.tensor(self.info.image_size, dtype=torch.float32)}

    def metrics(self, decoded, batch):
        truth = batch["centre"] * torch.tensor(self.info.image_size, dtype=torch.float32)
        return {"err_px": (decoded["centre"] - truth).norm(dim=1).double().numpy()}
'''

TASK_YAML = """
_target_: my_tasks.centroid.CentroidTask
scale: 1.0
"""

CONFIG_YAML = """
# @package _global_
defaults:
  - /task@tasks.pose: pose
  - /task@tasks.centroid: centroid
"""


@pytest.fixture
def new_task(tmp_path, monkeypatch):
    """``my_tasks/centroid.py`` on ``sys.path``; ``task/centroid.yaml`` and ``tasks/pc.yaml`` in an
    extra config dir."""
    pkg = tmp_path / "code" / "my_tasks"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "centroid.py").write_text(textwrap.dedent(TASK))
    conf = tmp_path / "conf"
    for group, name, text in (("task", "centroid", TASK_YAML), ("tasks", "pc", CONFIG_YAML)):
        (conf / group).mkdir(parents=True)
        (conf / group / f"{name}.yaml").write_text(textwrap.dedent(text))
    monkeypatch.syspath_prepend(str(tmp_path / "code"))
    return conf


@pytest.mark.slow
def test_value_new_task_trains_tracks_and_reports(new_task, toy_root, tmp_path, make_cfg):
    db = tmp_path / "mlflow.db"
    cfg = make_cfg(
        [
            f"hydra.searchpath=[file://{new_task}]",
            "tasks=pc",
            "experiment=quick",
            *TINY_MODEL,
            f"data.root={toy_root}",
            f"paths.output_dir={tmp_path / 'run'}",
            f"tracking.uri={empty_store(db)}",
            "tracking.experiment_name=ext",
            "trainer.max_epochs=1",
            "trainer.check_val_every_n_epoch=1",  # the quick profile validates every third epoch
            "data.batch_size=4",
        ]
    )
    metrics = train(cfg)
    # trained and tested: the new task's metrics sit beside P's, named by its code
    assert metrics["test/C/err_px_median"] > 0 and "test/P/speed_median" in metrics
    client = client_for(cfg.tracking.uri)
    exp_id = client.get_experiment_by_name("ext").experiment_id
    (run,) = client.search_runs([exp_id])
    assert run.data.metrics["test/C/err_px_median"] == pytest.approx(metrics["test/C/err_px_median"])
    meta = json.loads(run.data.tags["task_meta"])
    assert meta["C"] == {
        "name": "centroid",
        "pose": False,
        "headline": "err_px_median",
        "higher_is_better": False,
    }
    assert meta["P"]["pose"] and run.data.tags["tasks"] == "pc"
    # reported: the cell table shows C's headline beside P's median
    parent = client.create_run(exp_id, tags={"kind": "sweep", "sweep_id": "ext"}).info.run_id
    client.set_tag(run.info.run_id, "mlflow.parentRunId", parent)
    rep = report.build(client, exp_id, parent, tmp_path / "report", log_to_parent=False)
    text = (tmp_path / "report" / "report.md").read_text()
    assert "C err_px_median" in text and f"{metrics['test/C/err_px_median']:.3f}" in text
    assert report.pose_heads(rep.cells) == ["P"]
