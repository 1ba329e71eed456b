"""The grids' sweeper: Hydra's basic sweeper (the product of ``params``) plus ``extra`` cells after
it. Hydra finds sweepers only under ``hydra_plugins``; the logic is :mod:`mtlpose.sweep.sweeper`'s."""

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

from mtlpose.sweep.sweeper import with_extra


class GridSweeper(BasicSweeper):
    """:class:`BasicSweeper` with the ``extra`` cells of :func:`mtlpose.sweep.sweeper.with_extra`."""

    def __init__(self, max_batch_size: int | None = None, params=None, extra=None) -> None:
        super().__init__(max_batch_size=max_batch_size, params=params)
        self.extra = list(extra or [])

    def split_arguments(self, overrides, max_batch_size):  # an instance method here: it reads extra
        (jobs,) = BasicSweeper.split_arguments(overrides, None)
        jobs = with_extra(jobs, self.extra)
        if not max_batch_size:
            return [jobs]
        return list(BasicSweeper.split_overrides_to_chunks(jobs, max_batch_size))
