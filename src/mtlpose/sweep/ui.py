"""A URL that opens the MLflow UI on one sweep: its cells listed, the SPEED columns shown.

MLflow 3 keeps the runs table's state (filter, sort, visible columns) in the browser; a *shared view*
is that state stored as the experiment tag ``mlflow.sharedViewState.<key>`` and opened with
``#/experiments/<id>/runs?viewStateShareKey=<key>``. Each sweep stores one, keyed by its sweep id:
the filter lists the sweep's cells flat (the parent row is left out), with each pose head's median
SPEED, its 95 % interval and its IQR side by side in that order, each column wide enough for its
whole name (the UI would order them alphabetically and cut every name at 100 px), sorted by the
last head's median. The heads: those of the sweep's cells (their ``task_meta``
tags), or before any cell ran, every task config Hydra composes that produces a pose (in ``conf/task/``
and in every ``hydra.searchpath`` folder: P and H in this repository).

    python -m mtlpose.sweep.ui [tracking uri] [experiment]     # the latest sweep's URL
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

from mtlpose import runs
from mtlpose.record import store, tracking

__all__ = ["cell_heads", "columns", "header_width", "known_heads", "share_view", "ui_base", "view_url"]

SHARED_VIEW_TAG = "mlflow.sharedViewState."
VIEW_METRICS = (runs.SPEED_MEDIAN, *runs.BOUNDS, "speed_iqr")  # a head's columns, in their order
# A header's width for its name: ~7.5 px a character of the header's font, plus its padding and the
# sort arrow (a margin: the browser test measures that every name and value fits).
CHAR_PX, HEADER_PAD_PX = 7.5, 48


def known_heads(domains: Sequence[str] = (), folders: Sequence[str | Path] | None = None) -> list[str]:
    """The pose outputs of every ``task`` config in ``folders`` (config folders: inside a Hydra app
    the sources of its search path, ``hydra.runtime.config_sources``; by default ``conf/``), the
    first folder's config of a name kept: their codes in order, or ``<domain>/<code>`` for each test
    domain. Codes come from the task classes (the configs' ``_target_``), read from their source
    where the class spells ``code`` and ``produces_pose`` itself (:func:`_class_literals`): the
    launching process of a sweep never trains, and importing a task would import torch into it."""
    from omegaconf import OmegaConf

    from mtlpose.paths import CONF

    configs: dict[str, Path] = {}
    for folder in folders or [CONF]:
        for path in sorted(Path(folder, "task").glob("*.yaml")):
            configs.setdefault(path.stem, path)
    codes = [_pose_code(OmegaConf.load(configs[name])._target_) for name in sorted(configs)]
    return runs.outputs(sorted(c for c in codes if c), list(domains))


def _pose_code(target: str) -> str | None:
    """The code of the task class ``target`` if it produces a pose, else None."""
    found = _class_literals(target)
    if found is None or not {"code", "produces_pose"} <= set(found):
        from hydra.utils import get_class

        cls = get_class(target)  # inherited or computed: the class itself says
        found = {"code": cls.code, "produces_pose": cls.produces_pose}
    return found["code"] if found["produces_pose"] else None


def _class_literals(target: str) -> dict | None:
    """The constant class attributes of class ``target`` (``module.Class``) as its source assigns
    them, without importing its module; None when the source is not found."""
    import ast
    import importlib.util

    module, _, name = target.rpartition(".")
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    tree = ast.parse(Path(spec.origin).read_text())
    cls = next((n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == name), None)
    if cls is None:
        return None
    out = {}
    for node in cls.body:
        value = getattr(node, "value", None)
        targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
        for t in targets:
            if isinstance(t, ast.Name) and isinstance(value, ast.Constant):
                out[t.id] = value.value
    return out


def config_folders(sources) -> list[str]:
    """The folders of a Hydra app's file config sources (``hydra.runtime.config_sources``)."""
    return [s.path for s in sources if s.schema == "file"]


def cell_heads(client, exp_id: str, parent_id: str, domains: Sequence[str]) -> list[str]:
    """The pose outputs of a sweep's cells, from their ``task_meta`` tags, codes in order ([] before
    any cell ran)."""
    meta: dict[str, dict] = {}
    for run in tracking.children(client, exp_id, parent_id):
        meta.update(runs.read_task_meta(run.data.tags.get(runs.TASK_META)))
    return runs.pose_outputs(dict(sorted(meta.items())), domains)


def columns(heads: list[str]) -> list[str]:
    """The runs table's columns: each head's median, the bounds of its 95 % interval (seeds and test
    images, logged by the report) and its IQR, then the cell's tags."""
    return [
        *(f"metrics.`{runs.test_key(h, m)}`" for h in heads for m in VIEW_METRICS),
        "tags.`tasks`",
        "tags.`weighting`",
    ]


def header_width(column: str) -> int:
    """The width in px that shows a column's whole name (``metrics.`name``` shows as ``name``)."""
    name = column.split("`")[1] if "`" in column else column
    return round(HEADER_PAD_PX + CHAR_PX * len(name))


def ui_base(uri: str, port: int = 5000) -> str:
    """Where the UI of a tracking URI is served: the server itself, or ``mlflow ui`` on localhost."""
    return uri.rstrip("/") if uri.startswith(("http://", "https://")) else f"http://127.0.0.1:{port}"


def share_view(client, exp_id: str, sweep_id: str, heads: list[str] | None = None) -> str:
    """Store the sweep's view on the experiment; returns its share key."""
    heads = known_heads() if heads is None else heads
    shown = columns(heads)
    state = {
        "searchFilter": f"tags.{runs.SWEEP_ID} = '{sweep_id}' and tags.tasks != ''",
        "orderByKey": f"metrics.`{runs.test_key(heads[-1])}`" if heads else "attributes.start_time",
        "orderByAsc": True,
        "selectedColumns": shown,
        # the UI applies a stored order and widths (a view it saved itself carries them too)
        "columnOrder": shown,
        "columnWidths": {c: header_width(c) for c in shown},
    }
    client.set_experiment_tag(exp_id, SHARED_VIEW_TAG + sweep_id, json.dumps(state))
    return sweep_id


def view_url(base: str, exp_id: str, key: str) -> str:
    return f"{base}/#/experiments/{exp_id}/runs?viewStateShareKey={key}"


def main() -> None:
    uri = sys.argv[1] if len(sys.argv) > 1 else "sqlite:///outputs/mlflow.db"
    name = sys.argv[2] if len(sys.argv) > 2 else "quick"
    client = store.client_for(uri)
    exp = client.get_experiment_by_name(name)
    parent = tracking.latest_parent(client, exp.experiment_id) if exp else None
    if parent is None:
        print(f"no sweep in experiment {name!r} of {uri} yet: open {ui_base(uri)}")
        return
    tags = client.get_run(parent).data.tags
    domains = runs.split_domains(tags.get(runs.TEST_DOMAINS))
    heads = cell_heads(client, exp.experiment_id, parent, domains) or known_heads(domains)
    key = share_view(client, exp.experiment_id, tags[runs.SWEEP_ID], heads)
    print(f"sweep {tags[runs.SWEEP_ID]}: {view_url(ui_base(uri), exp.experiment_id, key)}")


if __name__ == "__main__":
    main()
