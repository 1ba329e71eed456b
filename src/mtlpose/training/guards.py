"""Checks that refuse a run before anything is built or tracked, with a message that says how to
fix the config: the task set against the data, the trainer against the machine."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from omegaconf import OmegaConf

from mtlpose.paths import CONF

__all__ = [
    "CPU_OVERRIDES",
    "CPU_OVERRIDES_KEEP",
    "AcceleratorUnavailableError",
    "TaskSetError",
    "check_tasks",
    "require_accelerator",
    "task_set_choices",
    "task_set_codes",
]


class TaskSetError(ValueError):
    """The chosen task configuration cannot run (empty, or it needs labels the dataset lacks)."""


def task_set_choices(conf_dir: Path = CONF) -> list[str]:
    """The task configurations, ``conf/tasks/*.yaml`` stems (e.g. ``p``, ``ph``, ``phbs``)."""
    return sorted(p.stem for p in (Path(conf_dir) / "tasks").glob("*.yaml"))


def task_set_codes(choice: str, conf_dir: Path = CONF) -> set[str]:
    """The codes of the tasks a configuration composes (``conf/tasks/<choice>.yaml`` names their
    ``task`` configs), from the task classes those configs build."""
    from hydra.utils import get_class

    conf_dir = Path(conf_dir)
    defaults = OmegaConf.load(conf_dir / "tasks" / f"{choice}.yaml").get("defaults") or []
    names = [v for d in defaults if isinstance(d, Mapping) for v in d.values()]  # /task@tasks.pose: pose
    return {get_class(OmegaConf.load(conf_dir / "task" / f"{n}.yaml")._target_).code for n in names}


def check_tasks(tasks, info, conf_dir: Path = CONF) -> None:
    """Fail before training if the task set is empty or needs labels the dataset does not have.

    Raises:
        TaskSetError: listing the valid configurations (those the dataset supports, if it is the data).
    """
    choices = task_set_choices(conf_dir)
    if not tasks:
        raise TaskSetError(f"no task selected: choose tasks=<configuration>, one of {' '.join(choices)}")
    lacking = {t.code: sorted(set(t.labels) - set(info.labels)) for t in tasks}
    lacking = {c: m for c, m in lacking.items() if m}
    if lacking:
        ok = [c for c in choices if not task_set_codes(c, conf_dir) & set(lacking)]
        what = "; ".join(f"{c} needs {', '.join(m)}" for c, m in lacking.items())
        raise TaskSetError(
            f"the dataset lacks labels these tasks need ({what}). "
            f"Configurations it supports: {' '.join(ok)} (all: {' '.join(choices)})"
        )


# Overrides that make a GPU profile (e.g. experiment=paper) run on a CPU:
CPU_OVERRIDES = ("trainer=default",)  # the CPU trainer (accelerator auto, 32-bit)
CPU_OVERRIDES_KEEP = (
    "trainer.accelerator=cpu",
)  # the profile's other keys kept (bf16 autocast runs on a CPU)

_CUDA_ACCELERATORS = {"gpu", "cuda"}
# Lightning refuses these precisions on a CPU (fp16 AMP has no CPU path; Transformer Engine is CUDA only).
_CUDA_PRECISIONS = {"16", "16-mixed", "transformer-engine", "transformer-engine-float16"}


class AcceleratorUnavailableError(RuntimeError):
    """The trainer config asks for a CUDA device (or a CUDA-only precision) that this machine lacks."""


def require_accelerator(trainer_cfg: Mapping) -> None:
    """Fail with the overrides that fix it when ``trainer_cfg`` needs CUDA and torch finds none.

    Lightning would fail later, with "No supported gpu backend found!" (``accelerator: gpu``) or a
    precision error, after the run was opened in MLflow and the network built.

    Raises:
        AcceleratorUnavailableError: naming the offending keys and the CPU overrides.
    """
    accelerator = str(trainer_cfg.get("accelerator", "auto")).lower()
    precision = str(trainer_cfg.get("precision", "32-true")).lower()
    wants_gpu = accelerator in _CUDA_ACCELERATORS
    wants_cuda_precision = precision in _CUDA_PRECISIONS
    if torch.cuda.is_available() and accelerator in (*_CUDA_ACCELERATORS, "auto"):
        _require_bf16(precision)
    if not (wants_gpu or wants_cuda_precision) or torch.cuda.is_available():
        return
    if accelerator == "gpu" and not wants_cuda_precision and torch.backends.mps.is_available():
        return  # Lightning's "gpu" is Apple's MPS device there
    asked = []
    if wants_gpu:
        asked.append(f"trainer.accelerator={accelerator}")
    if wants_cuda_precision:
        asked.append(f"trainer.precision={precision}")
    why = "torch was built without CUDA" if torch.version.cuda is None else "no CUDA device is visible"
    raise AcceleratorUnavailableError(
        f"the trainer config asks for a CUDA GPU ({', '.join(asked)}), but {why} "
        "(torch.cuda.is_available() is False). To run on this machine's CPU, add "
        f"`{' '.join(CPU_OVERRIDES)}` (the CPU trainer), or `{' '.join(CPU_OVERRIDES_KEEP)}` "
        "(the profile's other trainer settings kept); a GPU profile is slow on a CPU."
    )


def _require_bf16(precision: str) -> None:
    """bf16 needs compute capability 8.0 (Ampere) or newer; older GPUs would emulate it slowly or fail."""
    if not precision.startswith("bf16"):
        return
    if torch.cuda.is_bf16_supported(including_emulation=False):
        return
    major, minor = torch.cuda.get_device_capability()
    raise AcceleratorUnavailableError(
        f"trainer.precision={precision} needs a GPU of compute capability 8.0 or newer (bf16); "
        f"{torch.cuda.get_device_name()} has {major}.{minor}. Use trainer.precision=16-mixed "
        "(fp16 with a loss scaler) or trainer.precision=32-true."
    )
