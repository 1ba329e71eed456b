"""The report's one contact with MLflow: a sweep's runs read as DataFrames, their artifacts
downloaded, and the report logged back onto the parent run."""

from __future__ import annotations

import contextlib
import logging
import os
import tempfile
from pathlib import Path

import pandas as pd

from mtlpose import runs
from mtlpose.record import tracking

__all__ = [
    "cells",
    "fetch_figure",
    "front_cells",
    "grid_order",
    "log_bounds",
    "log_files",
    "per_image_scores",
    "profile_of",
]

log = logging.getLogger(__name__)

METRICS = "metrics."


@contextlib.contextmanager
def _uri(client):
    """``mlflow.search_runs`` reads the global tracking URI: the client's, for the call."""
    import mlflow

    before = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(client.tracking_uri)
    try:
        yield mlflow
    finally:
        mlflow.set_tracking_uri(before)


def _tag(found: pd.DataFrame, key: str, default: str = "") -> pd.Series:
    col = f"tags.{key}"
    return found[col].fillna(default) if col in found else pd.Series(default, index=found.index)


def cells(client, exp_id: str, parent_id: str) -> pd.DataFrame:
    """One row per child run: its tags, status and duration, then the metrics the report reads
    (:func:`mtlpose.runs.reported`: test scores, references, epoch weights, steps), by name."""
    return _frame(_search(client, exp_id, tracking.children_filter(parent_id)))


def front_cells(client, exp_id: str, grid: pd.DataFrame) -> pd.DataFrame:
    """The experiment's FINISHED fixed-weight cells (``weighting=static``, any launch: the front's)
    trained on the data of the ``grid``'s cells, one run per configuration (the newest; a reused
    one reads where it trained), as :func:`cells` gives them."""
    if grid.empty:
        return pd.DataFrame()
    found = _frame(
        _search(client, exp_id, f"tags.{runs.WEIGHTING} = 'static' and attributes.status = 'FINISHED'")
    )
    if found.empty:
        return found
    hashes = set(grid[runs.DATA_HASH]) - {""}
    found = found[found[runs.DATA_HASH].isin(hashes)] if hashes else found
    found = found.sort_values("start_time", ascending=False).drop_duplicates(runs.CONFIG_HASH)
    return found.sort_values([runs.TASKS, runs.WEIGHTING, runs.SEED]).reset_index(drop=True)


def _search(client, exp_id: str, filter_string: str) -> pd.DataFrame:
    with _uri(client) as mlflow:
        return mlflow.search_runs([exp_id], filter_string, max_results=5000, output_format="pandas")


def _frame(found: pd.DataFrame) -> pd.DataFrame:
    if found.empty:
        return pd.DataFrame()
    reused = _tag(found, runs.REUSED_FROM)
    seconds = (found.end_time.fillna(found.start_time) - found.start_time).dt.total_seconds()
    frame = pd.DataFrame(
        {
            "run_id": found.run_id,
            runs.TASKS: _tag(found, runs.TASKS, "?"),
            runs.WEIGHTING: _tag(found, runs.WEIGHTING, "?"),
            runs.SEED: _tag(found, runs.SEED, "0").astype(int),
            runs.SINGLE_TASK: _tag(found, runs.SINGLE_TASK) == "true",
            "status": found.status,
            runs.REUSED_FROM: reused,
            runs.ERROR: _tag(found, runs.ERROR),
            runs.TASK_META: _tag(found, runs.TASK_META, "{}"),
            runs.TEST_DOMAINS: _tag(found, runs.TEST_DOMAINS),
            runs.STOP_AFTER: _tag(found, runs.STOP_AFTER),
            runs.CONFIG_HASH: _tag(found, runs.CONFIG_HASH),
            runs.DATA_HASH: _tag(found, runs.DATA_HASH),
            runs.FIXED_WEIGHTS: _tag(found, runs.FIXED_WEIGHTS),
            runs.HELD_OF: _tag(found, runs.HELD_OF),
            runs.HELD_FROM: _tag(found, runs.HELD_FROM),
            "start_time": found.start_time,
            "wall_s": seconds.where(reused == "", 0.0),
        }
    )
    metrics = sorted(c for c in found if c.startswith(METRICS) and runs.reported(c[len(METRICS) :]))
    frame = pd.concat([frame, found[metrics].rename(columns=lambda c: c[len(METRICS) :])], axis=1)
    return frame.sort_values([runs.TASKS, runs.WEIGHTING, runs.SEED]).reset_index(drop=True)


def per_image_scores(client, cells: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """{run_id: per-image test table} of every FINISHED cell (a reused cell reads the run that trained)."""
    out = {}
    if cells.empty:
        return out
    os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] = "false"  # one bar per file otherwise
    with tempfile.TemporaryDirectory() as tmp:
        for row in cells[cells.status == "FINISHED"].itertuples():
            source = row.reused_from or row.run_id
            try:
                path = client.download_artifacts(source, runs.PER_IMAGE_ARTIFACT, str(Path(tmp) / source))
            except Exception as e:  # noqa: BLE001 - a cell without the CSV gets no interval, not a crash
                log.warning("no per-image scores for run %s: %s", source, e)
                continue
            out[row.run_id] = runs.read_rows(path)
    return out


def profile_of(client, cells: pd.DataFrame) -> dict[str, str]:
    """What the sweep trained, from the params of its first trained cell (the header of the report)."""
    done = cells[cells.status == "FINISHED"] if not cells.empty else cells
    if done.empty:
        return {}
    row = done.iloc[0]
    run = client.get_run(row.reused_from or row.run_id)
    params, tags = run.data.params, run.data.tags
    steps = run.data.metrics.get(runs.STEPS)
    p = {k: params.get(k, "?") for k in runs.CONFIG_PARAMS}
    poses, images = params.get(runs.PARAM_POSES), params.get(runs.PARAM_IMAGES, "?")
    out = {
        "profile": tags.get(runs.PROFILE, "?"),
        "data": (f"{poses}; {images} in " if poses else "") + p["data_root"],
        "input": f"{p['image_size']} px",
        "backbone": f"{p['backbone']}, weights {params.get(runs.PARAM_BACKBONE_WEIGHTS, '?')}, "
        f"{p['freeze']} leading stages frozen (the stem counts as one)",
        "training": f"{p['epochs']} epochs, "
        + (f"{int(steps)} steps, " if steps is not None else "")
        + f"batch {p['batch_size']}, lr {p['lr']}",
    }
    if tags.get(runs.PROFILE_NOTE):
        out["cannot show"] = tags[runs.PROFILE_NOTE]
    return out


def grid_order(client, parent_id: str) -> list[str]:
    """The strategies of the sweep's grid, in its order (the parent's ``grid/weighting`` tag)."""
    grid = client.get_run(parent_id).data.tags.get(runs.grid_tag(runs.WEIGHTING), "")
    return [w for w in grid.split(",") if w]


def fetch_figure(client, row, dest: Path) -> Path | None:
    """The first figure a cell's run logged (the qualitative one), copied to ``dest``; None without."""
    run_id = row.reused_from or row.run_id
    try:
        arts = [a.path for a in client.list_artifacts(run_id, runs.FIGURES_DIR) if a.path.endswith(".png")]
    except Exception as e:  # noqa: BLE001 - a missing artifact store should not sink the report
        log.warning("cannot list artifacts of %s: %s", run_id, e)
        return None
    if not arts:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        dest.write_bytes(Path(client.download_artifacts(run_id, arts[0], tmp)).read_bytes())
    return dest


def log_files(client, parent_id: str, files: list[Path]) -> None:
    for f in files:
        client.log_artifact(parent_id, str(f), runs.REPORT_DIR)


def log_bounds(client, bounds: pd.DataFrame) -> None:
    """Each cell's interval (rows: run_id, head, lo, hi) as metrics beside its median, 3 digits, for
    the MLflow runs table; a store that refuses is logged, not raised."""
    for r in bounds.itertuples():
        lo, hi = runs.bound_keys(r.head)
        try:
            client.log_metric(r.run_id, lo, round(r.lo, 3))
            client.log_metric(r.run_id, hi, round(r.hi, 3))
        except Exception as ex:  # noqa: BLE001
            log.warning("could not log the interval of run %s: %s", r.run_id, ex)
