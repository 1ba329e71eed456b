"""Checkpoint/resume of a real run keeps the strategy's state: DWA's loss history, GradNorm's L(0),
logits and their optimiser. Each run is stopped at the start of its last epoch (its resume point
kept), then restarted in the same folder, where it resumes and finishes."""

import csv

import pytest
import torch

from mtlpose.training.callbacks import WEIGHTS
from mtlpose.training.train import train
from tests.helpers.callbacks import CrashAtEpoch

PREFIX = "weighting."


def _strategy(state_dict):
    return {k[len(PREFIX) :]: v for k, v in state_dict.items() if k.startswith(PREFIX)}


def _stopped_then_resumed(train_config, out, name, epochs, *overrides):
    """(state at the resume point, state of the finished run) of a run stopped before its last epoch."""
    cfg = [f"weighting={name}", f"trainer.max_epochs={epochs}", "data.batch_size=8", *overrides]
    crash = [
        f"+callbacks.crash._target_={CrashAtEpoch.__module__}.CrashAtEpoch",
        f"+callbacks.crash.epoch={epochs - 1}",
    ]
    with pytest.raises(RuntimeError, match="stopped at epoch"):
        train(train_config(*cfg, *crash, out=out))
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["epoch"] == epochs - 2  # the last epoch trained before the stop
    train(train_config(*cfg, out=out))
    assert [r["epoch"] for r in csv.DictReader((out / "epochs.csv").open())] == [
        str(e) for e in range(epochs)
    ]
    done = torch.load(out / WEIGHTS, map_location="cpu", weights_only=False)  # no checkpoint left
    return _strategy(ckpt["state_dict"]), _strategy(done["state_dict"])


@pytest.mark.slow
def test_value_dwa_resume_continues_history(train_config, tmp_path):
    first, resumed = _stopped_then_resumed(train_config, tmp_path / "dwa", "dwa", 3)
    assert first["epochs_seen"] == 2
    assert not torch.allclose(first["weights"], torch.ones(2))  # epoch 2 uses the ratio of epochs 1 / 0
    torch.testing.assert_close(first["weights"].sum(), torch.tensor(2.0))
    assert resumed["epochs_seen"] == 3
    torch.testing.assert_close(resumed["history"][0], first["history"][1])


@pytest.mark.slow
@pytest.mark.parametrize("initial_loss", ["epoch_mean", "first_step"])
def test_value_gradnorm_resume_keeps_initial_losses_and_logits(train_config, tmp_path, initial_loss):
    """L(0) from the epoch-0 mean (epoch 0 trains with weights 1) or from the first step."""
    epochs = 3 if initial_loss == "epoch_mean" else 2
    first, resumed = _stopped_then_resumed(
        train_config, tmp_path / "gradnorm", "gradnorm", epochs, f"weighting.initial_loss={initial_loss}"
    )
    assert first["has_initial"] and (first["initial_losses"] > 0).all()
    assert first["logits.steps"] == 2  # 16 images, batch 8: the GradNorm steps before the last epoch
    assert not torch.allclose(first["logits.value"], torch.zeros(2))
    torch.testing.assert_close(resumed["initial_losses"], first["initial_losses"])  # not re-taken
    assert resumed["logits.steps"] == 4
    assert (resumed["logits.exp_avg_sq"] > 0).all()
