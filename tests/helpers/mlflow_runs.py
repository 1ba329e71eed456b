"""MLflow runs built by hand as a sweep records them: a cell's tags, its per-image test scores, a
finished (or failed) child run under a sweep's parent."""

import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from mtlpose import runs
from mtlpose.training.module import load_tasks

# the task objects of conf/task/, by code: a run tags what they are (task_meta)
TASKS = {t.code: t for t in load_tasks(["pose", "heatmap", "bbox", "segmentation"])}


def cell_tags(parent, tasks, weighting, seed, domains=()) -> dict[str, str]:
    """A child run's tags as a sweep job writes them (:class:`mtlpose.runs.Cell`)."""
    cell = runs.Cell(
        name=f"{tasks}-{weighting}-s{seed}",
        tasks=tasks,
        weighting=weighting,
        seed=seed,
        profile="quick",
        single_task=len(tasks) == 1,
        config_hash=f"{tasks}-{weighting}-{seed}",
        task_meta=runs.task_meta(TASKS[c] for c in tasks.upper()),
        test_domains=",".join(domains),
    )
    return {**cell.tags(), runs.PARENT: parent}


def log_per_image(client, run_id, scores: dict[str, dict[str, np.ndarray]]) -> None:
    """The per-image test CSV a training run logs, written by its writer: ``scores`` {test set:
    {column: values}}, the same file names on every test set (as SPEED+'s can be)."""
    sets = {}
    for split, cols in scores.items():
        n = len(next(iter(cols.values())))
        rows = [{"index": i, **{c: float(v[i]) for c, v in cols.items()}} for i in range(n)]
        sets[split] = (rows, [SimpleNamespace(filename=f"img{i:04d}.png") for i in range(n)])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / runs.PER_IMAGE
        runs.write_rows(path, sets)
        client.log_artifact(run_id, str(path), runs.EVAL_DIR)


def child_run(
    client, exp_id, parent, tasks, weighting, seed, metrics, status="FINISHED", per_image=None, tags=None
):
    """A child run of ``parent`` as a sweep job leaves it: the cell's tags (and ``tags``), ``metrics``,
    optionally per-image test scores ``per_image`` {column: values}, ended with ``status``. Returns
    its run id."""
    tags = {**cell_tags(parent, tasks, weighting, seed), **(tags or {})}
    run_id = client.create_run(exp_id, tags=tags).info.run_id
    for k, v in metrics.items():
        client.log_metric(run_id, k, v)
    if per_image is not None:  # {column: values}
        log_per_image(client, run_id, {runs.test_split(): per_image})
    client.set_terminated(run_id, status)
    return run_id
