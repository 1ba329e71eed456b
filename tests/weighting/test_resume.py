"""Checkpoint/resume of a real run keeps the strategy's state: DWA's loss history, GradNorm's L(0),
logits and their optimiser."""

import pytest
import torch

from mtlpose.training.train import train


def _state(out):
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    prefix = "weighting."
    return ckpt["epoch"], {k[len(prefix) :]: v for k, v in ckpt["state_dict"].items() if k.startswith(prefix)}


def _run(train_config, out, name, epochs):
    train(train_config(f"weighting={name}", f"trainer.max_epochs={epochs}", "data.batch_size=8", out=out))
    return _state(out)


@pytest.mark.slow
def test_value_dwa_resume_continues_history(train_config, tmp_path):
    out = tmp_path / "dwa"
    _, first = _run(train_config, out, "dwa", 2)
    assert first["epochs_seen"] == 2
    assert not torch.allclose(first["weights"], torch.ones(2))  # epoch 2 uses the ratio of epochs 1 / 0
    torch.testing.assert_close(first["weights"].sum(), torch.tensor(2.0))

    epoch, resumed = _run(train_config, out, "dwa", 3)  # same folder: resumes from last.ckpt
    assert epoch == 2 and resumed["epochs_seen"] == 3
    torch.testing.assert_close(resumed["history"][0], first["history"][1])


@pytest.mark.slow
def test_value_gradnorm_resume_keeps_initial_losses_and_logits(train_config, tmp_path):
    out = tmp_path / "gradnorm"
    _, first = _run(train_config, out, "gradnorm", 1)
    assert first["has_initial"] and (first["initial_losses"] > 0).all()
    assert first["logits.steps"] == 2  # 16 images, batch 8
    assert not torch.allclose(first["logits.value"], torch.zeros(2))

    _, resumed = _run(train_config, out, "gradnorm", 2)
    torch.testing.assert_close(resumed["initial_losses"], first["initial_losses"])  # not re-taken
    assert resumed["logits.steps"] == 4
    assert (resumed["logits.exp_avg_sq"] > 0).all()
