"""The GPU-profile check: a clear error naming CPU overrides that work, instead of Lightning's."""

import re

import lightning as L
import pytest
import torch
from omegaconf import OmegaConf

from mtlpose.training import guards
from mtlpose.training.guards import AcceleratorUnavailableError, require_accelerator


@pytest.fixture
def no_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)


def _trainer(**kw):
    return OmegaConf.create({"accelerator": "auto", "precision": "32-true", **kw})


@pytest.mark.parametrize(
    ("trainer", "asked"),
    [
        ({"accelerator": "gpu", "precision": "bf16-mixed"}, "trainer.accelerator=gpu"),
        ({"accelerator": "cuda"}, "trainer.accelerator=cuda"),
        ({"accelerator": "auto", "precision": "16-mixed"}, "trainer.precision=16-mixed"),
    ],
)
def test_cuda_config_without_cuda_names_the_cpu_overrides(no_cuda, trainer, asked):
    with pytest.raises(AcceleratorUnavailableError, match=r"torch\.cuda\.is_available\(\) is False") as err:
        require_accelerator(_trainer(**trainer))
    msg = str(err.value)
    assert " ".join(guards.CPU_OVERRIDES) in msg and " ".join(guards.CPU_OVERRIDES_KEEP) in msg
    assert f"({asked})" in msg


@pytest.mark.parametrize(
    "trainer",
    [{}, {"accelerator": "cpu"}, {"accelerator": "auto", "precision": "bf16-mixed"}],
)
def test_cpu_configs_pass_without_cuda(no_cuda, trainer):
    require_accelerator(_trainer(**trainer))


def _gpu(monkeypatch, capability):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(
        torch.cuda, "is_bf16_supported", lambda including_emulation=True: capability >= (8, 0)
    )
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: capability)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device=None: "Tesla V100-SXM2-32GB")


def test_gpu_config_passes_with_cuda(monkeypatch):
    _gpu(monkeypatch, (9, 0))
    require_accelerator(_trainer(accelerator="gpu", precision="bf16-mixed"))


@pytest.mark.parametrize("accelerator", ["gpu", "auto"])
def test_bf16_on_a_gpu_without_it_names_16_mixed(monkeypatch, accelerator):
    _gpu(monkeypatch, (7, 0))
    with pytest.raises(AcceleratorUnavailableError, match=r"compute capability 8\.0.*V100.* 7\.0") as err:
        require_accelerator(_trainer(accelerator=accelerator, precision="bf16-mixed"))
    assert "trainer.precision=16-mixed" in str(err.value)
    require_accelerator(_trainer(accelerator=accelerator, precision="16-mixed"))  # what it names runs
    require_accelerator(_trainer(accelerator="cpu", precision="bf16-mixed"))  # the CPU's bf16 is not asked


def _named_overrides(msg: str) -> list[list[str]]:
    """The override sets a message quotes in backticks."""
    return [part.split() for part in re.findall(r"`([^`]+)`", msg)]


def test_the_overrides_it_names_make_the_paper_profile_run_on_a_cpu(no_cuda, make_cfg):
    with pytest.raises(AcceleratorUnavailableError) as err:
        require_accelerator(make_cfg(["experiment=paper"]).trainer)
    named = _named_overrides(str(err.value))
    assert named == [list(guards.CPU_OVERRIDES), list(guards.CPU_OVERRIDES_KEEP)]
    for extra in named:
        cfg = make_cfg(["experiment=paper", *extra])
        require_accelerator(cfg.trainer)
        assert cfg.trainer.max_epochs == 40 and cfg.image_size == 512  # still the paper profile
        # and Lightning accepts it on this machine (no GPU backend needed)
        trainer = L.Trainer(
            **OmegaConf.to_container(cfg.trainer, resolve=True), logger=False, enable_checkpointing=False
        )
        assert trainer.accelerator.__class__.__name__ in ("CPUAccelerator", "CUDAAccelerator")


def test_train_checks_before_building_anything(no_cuda, make_cfg, tmp_path):
    from mtlpose.training.train import train

    cfg = make_cfg(["experiment=paper", f"paths.output_dir={tmp_path / 'run'}", "data.root=/nonexistent"])
    with pytest.raises(AcceleratorUnavailableError):
        train(cfg)
    assert not (tmp_path / "run").exists()
