"""``hydra/launcher=slurm`` (:mod:`.slurm_launcher`), for both apps: ``mtlpose-train``'s grids and
``mtlpose-render``'s shards."""


def register() -> None:
    """Register the SLURM launcher with Hydra: its scan of the ``hydra_plugins`` namespace does not
    see an editable install (see :func:`hydra_plugins.mtlpose_grid_sweeper.register`)."""
    from hydra.core.plugins import Plugins

    plugins = Plugins.instance()  # the scan first: it re-executes the submitit plugin's module
    from hydra_plugins.mtlpose_submitit_launcher.slurm_launcher import SlurmLauncher

    plugins.register(SlurmLauncher)
