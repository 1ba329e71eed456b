"""``mtlpose-train``: one cell of the grid (a task configuration x a weighting strategy), or with
``-m`` a grid of them (a sweep).

    mtlpose-train tasks=ph weighting=ew experiment=quick data.root=PATH
    mtlpose-train -m sweep=quick

Each job is a cell (:func:`mtlpose.sweep.job.run_cell`): its MLflow run opened (or reused) around
:func:`mtlpose.training.train.train`.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from hydra_plugins import mtlpose_grid_sweeper, mtlpose_submitit_launcher
from mtlpose.paths import CONF
from mtlpose.sweep import console
from mtlpose.sweep.job import run_cell
from mtlpose.sweep.ranks import job_ranks

__all__ = ["main"]

mtlpose_grid_sweeper.register()  # the grids' sweeper (conf/hydra/sweeper/grid.yaml)
mtlpose_submitit_launcher.register()  # hydra/launcher=slurm


def main() -> None:
    """The command. A stopped sweep (Ctrl-C, SIGTERM, SIGHUP) has said so on the console and
    recorded its cells KILLED: it exits with 130, without an interpreter traceback. A sweep with a
    FAILED cell exits with 1 after its report, so that a script or a CI job launching a grid can
    tell (a failed single run raises, and exits 1 too)."""
    try:
        _app()
    except KeyboardInterrupt:
        sys.exit(130)
    failed = console.failed_cells()
    if failed:
        print(f"{failed} FAILED cell{'s' * (failed > 1)}: exit status 1", file=sys.stderr, flush=True)
        sys.exit(1)


@hydra.main(config_path=str(CONF), config_name="train", version_base="1.3")
def _app(cfg: DictConfig) -> float | None:
    # The job's ranks before Lightning is imported: it reads its rank-zero-only rank at import.
    tasks = job_ranks()
    # Imported by the process that trains: a parallel launch's parent never does, and skips the
    # training stack's imports (~5 s of CPU a launch). Before run_cell, which quiets the handlers
    # Lightning attaches on import.
    from mtlpose.training.train import train

    return run_cell(cfg, train, tasks)


if __name__ == "__main__":
    main()
