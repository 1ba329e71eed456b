"""One cell trained by several processes that the launcher starts, one per device: SLURM's tasks
(``tasks_per_node = trainer.devices``), or submitit's local executor with several tasks.

Every task runs the same job. Rank 0 leads: it owns the cell's claim, its MLflow run and its status
line, and announces its decision (train under run X, or nothing to train) in the job's output
folder; the other ranks wait for it and train under that run, as DDP ranks whose logging Lightning
keeps to rank 0. An announcement names the job's attempt, so a requeued job never follows the
decision of its previous start.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Ranks", "check_devices", "job_ranks"]

log = logging.getLogger(__name__)

DECISION = ".rank0.json"  # in the job's output folder


@dataclass
class Ranks:
    """This process's place among the tasks of its job."""

    rank: int = 0
    world: int = 1
    attempt: str = ""  # the job's id and restart count: a requeue is a new attempt
    announced: bool = field(default=False, compare=False)

    @property
    def lead(self) -> bool:
        return self.rank == 0

    def announce(self, out: Path, run_id: str | None) -> None:
        """Rank 0's decision: train under ``run_id``, or (None) nothing to train. Once per attempt."""
        if self.world == 1 or self.announced:
            return
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / f"{DECISION}.tmp"
        tmp.write_text(json.dumps({"attempt": self.attempt, "run_id": run_id}))
        tmp.replace(out / DECISION)  # atomic: a follower reads all of it or nothing
        self.announced = True

    def wait(self, out: Path, timeout_s: float = 3600.0, poll_s: float = 0.5) -> str | None:
        """A follower's wait for rank 0's decision of this attempt: the run to train under, or None."""
        file, deadline = out / DECISION, time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                decision = json.loads(file.read_text())
            except (FileNotFoundError, json.JSONDecodeError):
                decision = None
            if decision is not None and decision.get("attempt") == self.attempt:
                return decision["run_id"]
            time.sleep(poll_s)
        raise TimeoutError(f"rank {self.rank}: rank 0 announced nothing in {file} for {timeout_s:.0f} s")


def job_ranks() -> Ranks:
    """The ranks of this job's tasks (one rank when the launcher started one task). Under
    submitit's local executor the torch.distributed variables are exported here, before Lightning
    is imported (it reads the rank of its rank-zero-only logging at import): Lightning then joins
    the tasks as processes started for it, as it does under SLURM, where it reads SLURM's own."""
    try:
        import submitit

        env = submitit.JobEnvironment()
    except (ImportError, RuntimeError):  # not a submitit job
        return Ranks()
    if env.num_tasks == 1:
        return Ranks()
    attempt = f"{env.job_id}:{os.environ.get('SLURM_RESTART_COUNT', '0')}"
    if env.cluster == "local":
        submitit.helpers.TorchDistributedEnvironment().export(set_cuda_visible_devices=False, overwrite=True)
        os.environ.setdefault("NODE_RANK", str(env.node))
    return Ranks(rank=env.global_rank, world=env.num_tasks, attempt=attempt)


def check_devices(trainer, launcher) -> None:
    """A submitit launcher's tasks and GPUs a node must be the devices Lightning trains on: otherwise
    ranks would wait for processes that never start. Raises a ValueError naming both."""
    if "submitit" not in str(launcher.get("_target_", "")).lower():
        return
    devices, tasks = trainer.get("devices", "auto"), int(launcher.get("tasks_per_node") or 1)
    gpus = int(launcher.get("gpus_per_node") or 0)
    n = int(devices) if str(devices).isdigit() else None
    if tasks > 1 and n != tasks:
        raise ValueError(
            f"hydra.launcher.tasks_per_node={tasks} starts {tasks} processes a node but "
            f"trainer.devices={devices}: set them equal (one process per device)"
        )
    if gpus and str(trainer.get("accelerator", "auto")) in ("gpu", "cuda", "auto") and n not in (None, gpus):
        raise ValueError(
            f"hydra.launcher.gpus_per_node={gpus} but trainer.devices={devices}: a job trains on "
            "the GPUs it is given, set them equal"
        )
