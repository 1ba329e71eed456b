"""A URL that opens the MLflow UI on one sweep: its cells listed, the SPEED columns shown.

MLflow 3 keeps the runs table's state (filter, sort, visible columns) in the browser; a *shared view*
is that state stored as the experiment tag ``mlflow.sharedViewState.<key>`` and opened with
``#/experiments/<id>/runs?viewStateShareKey=<key>``. Each sweep stores one, keyed by its sweep id:
the filter lists the sweep's cells flat (the parent row is left out), with the median SPEED and IQR
of every pose head (the tasks of ``conf/task/`` that produce a pose: P and H), sorted by the last.

    python -m mtlpose.sweep.ui [tracking uri] [experiment]     # the latest sweep's URL
"""

from __future__ import annotations

import json
import sys

from mtlpose.sweep import tracking

__all__ = ["columns", "pose_heads", "share_view", "ui_base", "view_url"]

SHARED_VIEW_TAG = "mlflow.sharedViewState."


def pose_heads(domains=()) -> list[str]:
    """The pose outputs of the tasks in ``conf/task/`` (from the task objects): their codes, or
    ``<domain>/<code>`` for each test domain (SPEED+)."""
    from mtlpose.paths import CONF, task_config

    tasks = {p.stem: task_config(p.stem) for p in sorted((CONF / "task").glob("*.yaml"))}
    return tracking.pose_outputs(tracking.task_meta(tasks), list(domains))


def columns(heads: list[str]) -> list[str]:
    """The runs table's columns: each head's median, the bounds of its 95 % interval (seeds and test
    images, logged by the report) and its IQR, then the cell's tags (the UI orders metrics
    alphabetically itself: median, _hi, _lo)."""
    metrics = ("speed_median", "speed_median_lo", "speed_median_hi", "speed_iqr")
    return [
        *(f"metrics.`test/{h}/{m}`" for h in heads for m in metrics),
        "tags.`tasks`",
        "tags.`weighting`",
    ]


def ui_base(uri: str, port: int = 5000) -> str:
    """Where the UI of a tracking URI is served: the server itself, or ``mlflow ui`` on localhost."""
    return uri.rstrip("/") if uri.startswith(("http://", "https://")) else f"http://127.0.0.1:{port}"


def share_view(client, exp_id: str, sweep_id: str, heads: list[str] | None = None) -> str:
    """Store the sweep's view on the experiment; returns its share key."""
    heads = pose_heads() if heads is None else heads
    state = {
        "searchFilter": f"tags.sweep_id = '{sweep_id}' and tags.tasks != ''",
        "orderByKey": f"metrics.`test/{heads[-1]}/speed_median`" if heads else "attributes.start_time",
        "orderByAsc": True,
        "selectedColumns": columns(heads),
    }
    client.set_experiment_tag(exp_id, SHARED_VIEW_TAG + sweep_id, json.dumps(state))
    return sweep_id


def view_url(base: str, exp_id: str, key: str) -> str:
    return f"{base}/#/experiments/{exp_id}/runs?viewStateShareKey={key}"


def main() -> None:
    uri = sys.argv[1] if len(sys.argv) > 1 else "sqlite:///outputs/mlflow.db"
    name = sys.argv[2] if len(sys.argv) > 2 else "quick"
    client = tracking.client_for(uri)
    exp = client.get_experiment_by_name(name)
    parent = tracking.latest_parent(client, exp.experiment_id) if exp else None
    if parent is None:
        print(f"no sweep in experiment {name!r} of {uri} yet: open {ui_base(uri)}")
        return
    tags = client.get_run(parent).data.tags
    domains = tracking.split_domains(tags.get("test_domains", ""))
    key = share_view(client, exp.experiment_id, tags["sweep_id"], pose_heads(domains))
    print(f"sweep {tags['sweep_id']}: {view_url(ui_base(uri), exp.experiment_id, key)}")


if __name__ == "__main__":
    main()
