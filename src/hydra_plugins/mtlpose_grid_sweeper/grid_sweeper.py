"""The grids' sweeper (``hydra/sweeper=grid``): Hydra's basic sweeper (the product of ``params``),
further products (``also``) and ``extra`` cells. Hydra finds sweepers only under ``hydra_plugins``;
the sweep imports the grid's logic from here (the console counts a grid's jobs by :func:`expand`)
and this module nothing of it.

A product gives every cell one seed. ``extra`` adds cells beyond it, each ``{match: {key: value},
set: [overrides]}``: a copy of the first job of the product whose overrides hold every ``match``
value, with ``set`` applied on top (replacing the same key). The quick and paper grids use it for
further seeds of a calibration subset (the seed-to-seed spread that the report's intervals include,
checked by A/A pairs) and a check cell (the same network stopped early: the power check). An extra
cell that matches no job of a grid narrowed on the command line is dropped.

``also`` adds whole products after the first, each a mapping like ``params`` with the command line
applied to it too (a key on the command line replaces the product's): a grid of several shapes, as
the fixed-weight front (``sweeps/front.yaml``: the PH weights, the PS weights, the held-fixed twins).

    hydra:
      sweeper:
        _target_: hydra_plugins.mtlpose_grid_sweeper.grid_sweeper.GridSweeper
        params: {tasks: "p,ph", weighting: "ew,dwa"}
        also:
          - {tasks: ps, weighting: ew}
        extra:
          - {match: {tasks: ph, weighting: ew}, set: [seed=1]}
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

__all__ = ["GridSweeper", "expand", "with_also", "with_extra"]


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


def _product(params: Mapping | None, cli_overrides: Sequence[str]) -> list[list[str]]:
    """The jobs of one product: ``params``, then the command line (whose keys replace the params')."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    args = [f"{k}={v}" for k, v in (params or {}).items()] + list(cli_overrides)
    (jobs,) = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(args), None)
    return jobs


def with_also(jobs: list[list[str]], also: Iterable[Mapping] | None, cli_overrides: Sequence[str]):
    """``jobs`` followed by the jobs of each further product in ``also`` not already among them."""
    out = [list(j) for j in jobs]
    for params in also or ():
        out += [j for j in _product(params, cli_overrides) if j not in out]
    return out


def expand(params: Mapping | None, cli_overrides: Sequence[str], extra=None, also=None) -> list[list[str]]:
    """Every job of a grid: the product of ``params`` and the command line, the ``also`` products,
    then ``extra``."""
    return with_extra(with_also(_product(params, cli_overrides), also, cli_overrides), extra)


class GridSweeper(BasicSweeper):
    """:class:`BasicSweeper` with the ``also`` products of :func:`with_also` and the ``extra`` cells
    of :func:`with_extra`."""

    def __init__(self, max_batch_size: int | None = None, params=None, extra=None, also=None) -> None:
        super().__init__(max_batch_size=max_batch_size, params=params)
        self.extra = list(extra or [])
        self.also = list(also or [])
        self._cli: list[str] = []

    def sweep(self, arguments: list[str]):
        self._cli = list(arguments)  # the command line, which applies to the also products too
        return super().sweep(arguments)

    def split_arguments(self, overrides, max_batch_size):  # an instance method here: it reads extra
        (jobs,) = BasicSweeper.split_arguments(overrides, None)
        jobs = with_extra(with_also(jobs, self.also, self._cli), self.extra)
        if not max_batch_size:
            return [jobs]
        return list(BasicSweeper.split_overrides_to_chunks(jobs, max_batch_size))
