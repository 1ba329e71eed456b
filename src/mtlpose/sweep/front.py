"""The fixed-weight front's launch (``sweeps/front.yaml``): the grid sweep it adds to, and the
held-fixed twins' weights, read from the runs of the cells they copy.

A twin (``weighting=static weighting.of=<strategy>``) trains with the mean weights that its strategy's
cell of the grid applied over its training steps (the mean of its ``weight/<code>_epoch`` history:
every epoch has the same number of steps), held fixed. The cell is the grid sweep's FINISHED run of
the same tasks, strategy and seed (not a check cell); a reused cell is read where it trained. The
launch checks every twin's cell before any job starts (:func:`missing`), and each twin's job reads
its weights before its record opens (:func:`hold`), so that the weights are part of its config and
its identity: a relaunch reuses the twin while the cell it copies is the same run.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence

from omegaconf import DictConfig, open_dict

from mtlpose import runs
from mtlpose.record import store, tracking

__all__ = ["grid_parent", "hold", "mean_weights", "missing", "source_run", "twin_jobs"]

DIGITS = 4  # significant digits of a held weight: a readable config, the same on every relaunch


def grid_parent(client, exp_id: str, exp_name: str) -> str:
    """The experiment's latest grid sweep (its parent run), which a front launch adds to."""
    parent = tracking.latest_parent(client, exp_id)
    if parent is None:
        raise ValueError(
            f"the fixed-weight front adds to a grid sweep of experiment {exp_name!r}, which has none: "
            "run the grid first (make sweep)"
        )
    return parent


def source_run(client, exp_id: str, parent: str, tasks: str, of: str, seed: int):
    """The run that trained the grid's ``<tasks>-<of>-s<seed>`` cell of sweep ``parent`` (FINISHED, not
    a check cell; a reused cell's original), or None."""
    found = client.search_runs(
        [exp_id],
        filter_string=f"{tracking.children_filter(parent)} and tags.{runs.TASKS} = '{tasks}' "
        f"and tags.{runs.WEIGHTING} = '{of}' and tags.{runs.SEED} = '{seed}' "
        "and attributes.status = 'FINISHED'",
        max_results=50,
    )
    found = [r for r in found if not r.data.tags.get(runs.STOP_AFTER)]
    if not found:
        return None
    reused = found[0].data.tags.get(runs.REUSED_FROM)
    return client.get_run(reused) if reused else found[0]


def mean_weights(client, run) -> dict[str, float]:
    """{code: the mean of the run's per-epoch weights}, in the run's task order."""
    out = {}
    for code in runs.read_task_meta(run.data.tags.get(runs.TASK_META, "{}")):
        history = client.get_metric_history(run.info.run_id, runs.weight_key(code))
        if not history:
            raise ValueError(f"run {run.info.run_id} logged no {runs.weight_key(code)}: no weights to hold")
        mean = sum(m.value for m in history) / len(history)
        out[code] = float(f"{mean:.{DIGITS}g}")
    return out


def _value(job: Sequence[str], key: str, default: str | None = None) -> str | None:
    return next((o.split("=", 1)[1] for o in job if o.split("=", 1)[0].lstrip("+") == key), default)


def twin_jobs(jobs: Iterable[Sequence[str]], seed: int = 0) -> list[tuple[str, str, int]]:
    """(tasks, strategy, seed) of every job of a launch that holds a strategy's weights fixed."""
    out = []
    for job in jobs:
        of = _value(job, "weighting.of")
        if of and of != "null":
            out.append((_value(job, runs.TASKS, "?"), of, int(_value(job, runs.SEED, str(seed)))))
    return out


def missing(client, exp_id: str, parent: str, twins: Iterable[tuple[str, str, int]]) -> list[str]:
    """The run names of the grid cells the twins copy that sweep ``parent`` has not FINISHED."""
    return [
        f"{tasks}-{of}-s{seed}"
        for tasks, of, seed in dict.fromkeys(twins)
        if source_run(client, exp_id, parent, tasks, of, seed) is None
    ]


def hold(client, cfg: DictConfig, tasks: str) -> None:
    """A twin's config (``weighting.of`` set) completed in place: ``weighting.weights`` the mean
    weights of its strategy's cell, ``weighting.source`` that cell's run. The grid sweep is the front
    launch's (its jobs' environment), else the experiment's latest. Raises ValueError naming the
    missing cell."""
    of = cfg.weighting.get("of")
    if not of or cfg.weighting.get("source"):
        return
    name = cfg.tracking.experiment_name
    exp_id = store.experiment_id(client, name)
    parent = os.environ.get(runs.FRONT_ENV) or grid_parent(client, exp_id, name)
    run = source_run(client, exp_id, parent, tasks, of, int(cfg.seed))
    if run is None:
        raise ValueError(
            f"weighting.of={of}: the grid sweep (parent run {parent}) of experiment {name!r} has no "
            f"FINISHED {tasks}-{of}-s{cfg.seed} cell whose weights to hold; train it first "
            f"(mtlpose-train -m sweep=quick tasks={tasks} weighting={of})"
        )
    with open_dict(cfg):
        for code, w in mean_weights(client, run).items():
            cfg.weighting.weights[code] = w
        cfg.weighting.source = run.info.run_id
