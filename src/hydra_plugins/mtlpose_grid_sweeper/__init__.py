"""``hydra/sweeper=grid`` (:mod:`.grid_sweeper`): the grids' sweeper and their logic."""


def register() -> None:
    """Register the grid sweeper with Hydra. Hydra scans the ``hydra_plugins`` namespace for plugins,
    and an editable install's import hook is invisible to that scan, so the apps register their
    plugins by hand, after the scan (which re-executes Hydra's own plugin modules, the basic
    sweeper's among them: the class is imported after it, or it would extend a BasicSweeper the scan
    has replaced, and its ``super()`` would fail)."""
    from hydra.core.plugins import Plugins

    plugins = Plugins.instance()  # the scan, first
    from hydra_plugins.mtlpose_grid_sweeper.grid_sweeper import GridSweeper

    plugins.register(GridSweeper)
