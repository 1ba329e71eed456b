"""The grids' sweeper (``hydra/sweeper=grid``): Hydra's basic sweeper (the product of ``params``)
plus ``extra`` cells. Hydra finds sweepers only under ``hydra_plugins``; the sweep imports the grid's
logic from here (the console counts a grid's jobs by :func:`expand`) and this module nothing of it.

A product gives every cell one seed. ``extra`` adds cells beyond it, each ``{match: {key: value},
set: [overrides]}``: a copy of the first job of the product whose overrides hold every ``match``
value, with ``set`` applied on top (replacing the same key). The quick and paper grids use it for
further seeds of a calibration subset (the seed-to-seed spread that the report's intervals include,
checked by A/A pairs) and a check cell (the same network stopped early: the power check). An extra
cell that matches no job of a grid narrowed on the command line is dropped.

    hydra:
      sweeper:
        _target_: hydra_plugins.mtlpose_grid_sweeper.grid_sweeper.GridSweeper
        params: {tasks: "p,ph", weighting: "ew,dwa"}
        extra:
          - {match: {tasks: ph, weighting: ew}, set: [seed=1]}
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

__all__ = ["GridSweeper", "expand", "with_extra"]


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def with_extra(jobs: list[list[str]], extra: Iterable[Mapping] | None) -> list[list[str]]:
    """``jobs`` (each a list of ``key=value``) followed by the ``extra`` cells that match one of them."""
    out = [list(j) for j in jobs]
    for spec in extra or ():
        want = {f"{k}={v}" for k, v in (spec.get("match") or {}).items()}
        job = next((j for j in jobs if want <= set(j)), None)
        if job is None:
            continue
        changes = list(spec.get("set") or [])
        keys = {_key(o) for o in changes}
        new = [o for o in job if _key(o) not in keys] + changes
        if new not in out:
            out.append(new)
    return out


def expand(params: Mapping | None, cli_overrides: Sequence[str], extra=None) -> list[list[str]]:
    """Every job of a grid: the product of ``params`` and the command line, then ``extra``."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    args = [f"{k}={v}" for k, v in (params or {}).items()] + list(cli_overrides)
    (jobs,) = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(args), None)
    return with_extra(jobs, extra)


class GridSweeper(BasicSweeper):
    """:class:`BasicSweeper` with the ``extra`` cells of :func:`with_extra`."""

    def __init__(self, max_batch_size: int | None = None, params=None, extra=None) -> None:
        super().__init__(max_batch_size=max_batch_size, params=params)
        self.extra = list(extra or [])

    def split_arguments(self, overrides, max_batch_size):  # an instance method here: it reads extra
        (jobs,) = BasicSweeper.split_arguments(overrides, None)
        jobs = with_extra(jobs, self.extra)
        if not max_batch_size:
            return [jobs]
        return list(BasicSweeper.split_overrides_to_chunks(jobs, max_batch_size))
