"""The paper profile as a user with a GPU or a cluster starts it, shrunk to a CPU: every setting of
``sweep=paper`` as it stands (bf16-mixed, fused AdamW, clipping, the lr milestones, validation every
epoch on the fixed subset, the figure, the weights, the second seeds and the check cell of the
report), with only the sizes and the device overridden, and the ImageNet backbone replaced by a
staged weights file (how offline compute nodes train: docs/clusters.md)."""

import pandas as pd
import pytest
import timm
import torch
from omegaconf import OmegaConf

from mtlpose.data.toy import write_toy_dataset
from mtlpose.paths import CONF
from mtlpose.record.store import client_for
from tests.helpers.stores import empty_store
from tests.helpers.sweeps import PAPER_SHRUNK, launch, runs_by_name

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def stage_weights(arch: str, path) -> None:
    """Stage a backbone's weights once on shared storage, as docs/clusters.md does for the paper's
    ``efficientnet_b0`` (there with ``pretrained=True`` on a machine that reaches the hub)."""
    torch.save(timm.create_model(arch).state_dict(), path)


def test_the_paper_profile_shrunk_trains_every_cell_with_its_outputs(tmp_path):
    profile = OmegaConf.load(CONF / "trainer" / "gpu.yaml")
    assert profile.precision == "bf16-mixed"  # what the cells below must run under
    model = OmegaConf.load(CONF / "model" / "default.yaml")
    assert model.optim.optimizer.get("fused") is True and model.optim.grad_clip > 0
    data = write_toy_dataset(tmp_path / "toy")
    weights = tmp_path / "shared" / "test_efficientnet.pth"
    weights.parent.mkdir()
    stage_weights("test_efficientnet", weights)
    uri = empty_store(tmp_path / "mlflow.db")
    log = launch(
        tmp_path / "s",
        uri,
        "tasks=p,ph",
        "weighting=ew",
        f"data.root={data}",
        f"model.backbone.pretrained={weights}",
        grid="paper",
        extra=PAPER_SHRUNK,
    )
    assert "0 failed" in log, log[-3000:]
    client = client_for(uri)
    parent, kids = runs_by_name(client, "s")
    assert sorted(kids) == ["p-s0", "p-s1", "ph-ew-s0", "ph-ew-s0-stop34", "ph-ew-s0-stop67", "ph-ew-s1"]
    for name, r in kids.items():
        assert r.info.status == "FINISHED", (name, r.data.tags.get("error"))
        p = r.data.params
        assert r.data.tags["profile"] == "paper" and p["precision"] == "bf16-mixed", name
        assert p["backbone_weights"] == str(weights), name
        files = {a.path for a in client.list_artifacts(r.info.run_id, "model")}
        assert "model/weights.pt" in files, name
        assert "figures/qualitative.png" in {
            a.path for a in client.list_artifacts(r.info.run_id, "figures")
        }, name
        steps = {"ph-ew-s0-stop34": 2, "ph-ew-s0-stop67": 4}.get(name, 6)  # 1, 2 or 3 epochs
        assert r.data.metrics["train/steps"] == steps, name
    report = tmp_path / "s" / "report"
    md = (report / "report.md").read_text()
    assert "A/A check" in md and "Power" in md and "The paper's claims" in md
    aa = pd.read_csv(report / "aa.csv")
    assert sorted(set(aa.config)) == ["P", "PH-EW"]
    assert parent.info.status == "FINISHED"
