"""The SLURM launcher of ``hydra/launcher=slurm``: hydra-submitit-launcher's, collecting every job's
result. Hydra finds launchers only under ``hydra_plugins``; the logic is :mod:`mtlpose.sweep.slurm`'s."""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, filter_overrides
from hydra_plugins.hydra_submitit_launcher import submitit_launcher
from omegaconf import OmegaConf

from mtlpose import runs

log = logging.getLogger(__name__)


class SlurmLauncher(submitit_launcher.SlurmLauncher):
    """submitit's SLURM launcher whose launch survives a job that ends without a result (cancelled,
    killed by the node, crashed at import): submitit's ``results()`` raises for it, which would end
    the launch and leave the other jobs unreported. Such a job is recorded FAILED on the console and
    in its cell's run (:func:`mtlpose.sweep.slurm.record_lost`); the other jobs are collected as
    they end."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import submitit

        assert self.config is not None and len(job_overrides) > 0
        params = dict(self.params)
        executor = submitit.AutoExecutor(
            cluster=self._EXECUTOR,
            folder=params.pop("submitit_folder"),
            **{f"{self._EXECUTOR}_max_num_timeout": params.pop("max_num_timeout")}
            if "max_num_timeout" in params
            else {},
        )
        base = set(OmegaConf.structured(submitit_launcher.BaseQueueConf).keys())
        prefixed = {k if k in base else f"{self._EXECUTOR}_{k}": v for k, v in params.items()}
        executor.update_parameters(**prefixed)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        if "mode" in self.config.hydra.sweep:
            os.chmod(sweep_dir, mode=int(str(self.config.hydra.sweep.mode), 8))
        nums = [initial_job_idx + i for i in range(len(job_overrides))]
        for num, overrides in zip(nums, job_overrides, strict=True):
            log.info(f"\t#{num} : {' '.join(filter_overrides(overrides))}")
        args = [
            (list(o), "hydra.sweep.dir", num, f"job_id_for_{num}", Singleton.get_state())
            for num, o in zip(nums, job_overrides, strict=True)
        ]
        jobs = executor.map_array(self, *zip(*args, strict=True))
        done = zip(jobs, nums, job_overrides, strict=True)
        return [self._result(job, num, list(o)) for job, num, o in done]

    def _result(self, job, num: int, overrides: list[str]) -> JobReturn:
        from submitit.core.utils import UncompletedJobError

        from mtlpose.sweep import slurm  # here: the renderer launches through this class too

        try:
            return job.results()[0]
        except UncompletedJobError as e:  # FailedJobError too: an error outside Hydra's run_job
            state = job.state
            log.warning(
                "SLURM job %s (job %d of the sweep) ended %s without a result: %s", job.job_id, num, state, e
            )
            slurm.record_lost(
                self.config.hydra.sweep.dir,
                os.environ.get(runs.PARENT_ENV),
                num,
                overrides,
                str(job.job_id),
                state,
                str(job.paths.stdout),
                str(OmegaConf.select(self.config, "tracking.uri", default="")) or None,
            )
            # recorded: the sweep goes on to its report (a FAILED return would end it here)
            return JobReturn(overrides=overrides, status=JobStatus.COMPLETED, _return_value=None)
