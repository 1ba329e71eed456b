"""One GPU per parallel job on a machine with several: joblib's worker processes would otherwise
train every job on ``cuda:0``. Each worker takes a free slot, a lock file in the sweep folder held
for the process's life (a worker runs job after job, and CUDA, once started, keeps its device), and
then sees that GPU alone through ``CUDA_VISIBLE_DEVICES``, set before CUDA starts. SLURM and Ray
give each job its GPUs themselves.
"""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

__all__ = ["slot_for_job", "take_slot", "visible_gpus"]

_held: dict = {}  # this process's slot: {"gpu": id, "lock": the open lock file}


def visible_gpus() -> list[str]:
    """The GPUs this process may use: ``CUDA_VISIBLE_DEVICES`` when set, else every one (counted
    through NVML, which does not start CUDA)."""
    listed = os.environ.get("CUDA_VISIBLE_DEVICES")
    if listed is not None:
        return [d.strip() for d in listed.split(",") if d.strip()]
    import torch

    return [str(i) for i in range(torch.cuda.device_count())]


def take_slot(folder: str | Path, parallel: int, timeout_s: float = 600.0) -> str | None:
    """This process's GPU among the visible ones, free of the other workers' (a lock in ``folder``);
    None when there is nothing to share (one job at a time, or fewer than two GPUs)."""
    if "gpu" in _held:
        return _held["gpu"]
    gpus = visible_gpus()
    if parallel < 2 or len(gpus) < 2:
        return None
    if parallel > len(gpus):
        raise ValueError(
            f"hydra.launcher.n_jobs={parallel} runs {parallel} jobs side by side on {len(gpus)} GPUs "
            f"(CUDA_VISIBLE_DEVICES={','.join(gpus)}): one GPU a job, set n_jobs <= {len(gpus)}"
        )
    folder = Path(folder) / ".gpu_slots"
    folder.mkdir(parents=True, exist_ok=True)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:  # a worker that just ended may still hold its lock
        for gpu in gpus:
            lock = open(folder / f"gpu-{gpu}.lock", "w")  # noqa: SIM115 - held for the process's life
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                lock.close()
                continue
            os.environ["CUDA_VISIBLE_DEVICES"] = gpu
            _held.update(gpu=gpu, lock=lock)
            return gpu
        time.sleep(0.5)
    raise TimeoutError(f"no free GPU slot in {folder} after {timeout_s:.0f} s")


def slot_for_job(trainer, launcher, sweep_dir: str | Path) -> str | None:
    """The slot of a job of joblib's parallel launcher training on one device; None otherwise."""
    if "joblib" not in str(launcher.get("_target_", "")).lower():
        return None
    if (
        str(trainer.get("accelerator", "auto")) not in ("gpu", "cuda", "auto")
        or str(trainer.get("devices")) != "1"
    ):
        return None
    return take_slot(sweep_dir, int(launcher.get("n_jobs") or 1))
