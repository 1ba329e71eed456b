"""The sweep's shared MLflow view (the browser test in test_sweep.py opens it for real)."""

import json
import textwrap

from mtlpose import runs
from mtlpose.paths import CONF
from mtlpose.record.store import experiment_id
from mtlpose.sweep import ui
from tests.helpers.mlflow_runs import cell_tags


def test_a_sweep_stores_its_view_and_the_url_opens_it(store):
    _, client = store
    exp_id = experiment_id(client, "view")
    key = ui.share_view(client, exp_id, "20260101-120000")
    state = json.loads(client.get_experiment(exp_id).tags[f"mlflow.sharedViewState.{key}"])
    assert state["searchFilter"] == "tags.sweep_id = '20260101-120000' and tags.tasks != ''"
    assert "metrics.`test/H/speed_median`" in state["selectedColumns"]
    # the filter MLflow will run lists the sweep's cells and not its parent
    parent = client.create_run(exp_id, tags={"sweep_id": "20260101-120000", "kind": "sweep"}).info.run_id
    cell = client.create_run(exp_id, tags={"sweep_id": "20260101-120000", "tasks": "ph"}).info.run_id
    client.create_run(exp_id, tags={"sweep_id": "other", "tasks": "ph"})
    found = {r.info.run_id for r in client.search_runs([exp_id], state["searchFilter"])}
    assert found == {cell} and parent not in found
    url = ui.view_url(ui.ui_base("sqlite:///x/mlflow.db"), exp_id, key)
    assert url == f"http://127.0.0.1:5000/#/experiments/{exp_id}/runs?viewStateShareKey=20260101-120000"
    assert ui.ui_base("http://mlflow.internal:5000/") == "http://mlflow.internal:5000"


def test_a_speedplus_sweeps_view_shows_each_domains_columns(store):
    """With test domains the view's columns are each pose head's SPEED on each domain, side by side,
    and the rows are sorted by a column the runs have."""
    _, client = store
    exp_id = experiment_id(client, "view-domains")
    heads = ui.known_heads(["lightbox", "sunlamp"])
    assert heads == ["lightbox/H", "sunlamp/H", "lightbox/P", "sunlamp/P"]
    key = ui.share_view(client, exp_id, "d", heads)
    state = json.loads(client.get_experiment(exp_id).tags[f"mlflow.sharedViewState.{key}"])
    assert state["selectedColumns"][:4] == [
        "metrics.`test/lightbox/H/speed_median`",
        "metrics.`test/lightbox/H/speed_median_lo`",  # the interval the report logs on each cell
        "metrics.`test/lightbox/H/speed_median_hi`",
        "metrics.`test/lightbox/H/speed_iqr`",
    ]
    assert state["orderByKey"] == "metrics.`test/sunlamp/P/speed_median`"
    # the columns stay in that order and each is as wide as its name needs (the UI would sort them
    # alphabetically and cut each name at 100 px; the browser test measures the fit)
    assert state["columnOrder"] == state["selectedColumns"]
    widths = state["columnWidths"]
    assert set(widths) == set(state["selectedColumns"])
    assert (
        widths["metrics.`test/lightbox/H/speed_median_lo`"]
        > widths["metrics.`test/lightbox/H/speed_iqr`"]
        > 100
    )
    runs = [client.create_run(exp_id, tags={"sweep_id": "d", "tasks": "ph"}).info.run_id for _ in range(2)]
    for run, v in zip(runs, (0.7, 0.5), strict=True):
        client.log_metric(run, "test/sunlamp/P/speed_median", v)
    found = client.search_runs([exp_id], state["searchFilter"], order_by=[state["orderByKey"] + " ASC"])
    assert [r.info.run_id for r in found] == runs[::-1]  # MLflow sorts by the domain's column


def test_the_ui_command_prints_the_latest_sweeps_view_with_its_domains(store, monkeypatch, capsys):
    uri, client = store
    exp_id = experiment_id(client, "view-cli")
    tags = {"kind": runs.SWEEP_KIND, "sweep_id": "s1", "test_domains": "lightbox,sunlamp"}
    client.create_run(exp_id, tags=tags)
    monkeypatch.setattr("sys.argv", ["ui", uri, "view-cli"])
    ui.main()
    assert capsys.readouterr().out.strip() == f"sweep s1: {ui.view_url(ui.ui_base(uri), exp_id, 's1')}"
    state = json.loads(client.get_experiment(exp_id).tags["mlflow.sharedViewState.s1"])
    assert "metrics.`test/sunlamp/P/speed_median`" in state["selectedColumns"]


CENTROID = """
from mtlpose.tasks.pose import PoseTask


class CentroidPose(PoseTask):
    code = "C"
"""


def test_the_view_shows_a_pose_task_of_another_config_folder(tmp_path, monkeypatch):
    """A task added through hydra.searchpath (a config folder of its own) is in the view: the sweep's
    callback passes every folder of Hydra's search path."""
    (tmp_path / "code" / "centroid_task.py").parent.mkdir()
    (tmp_path / "code" / "centroid_task.py").write_text(textwrap.dedent(CENTROID))
    monkeypatch.syspath_prepend(str(tmp_path / "code"))
    (tmp_path / "conf" / "task").mkdir(parents=True)
    (tmp_path / "conf" / "task" / "centroid.yaml").write_text("_target_: centroid_task.CentroidPose\n")
    assert ui.known_heads() == ["H", "P"]
    assert ui.known_heads((), [CONF, tmp_path / "conf"]) == ["C", "H", "P"]


def test_a_sweeps_view_shows_the_heads_its_cells_ran(store):
    """Once cells ran, the UI command shows their pose heads (their task_meta tags), not the config's."""
    _, client = store
    exp_id = experiment_id(client, "view-cells")
    parent = client.create_run(exp_id, tags={"kind": runs.SWEEP_KIND, "sweep_id": "c"}).info.run_id
    client.create_run(exp_id, tags=cell_tags(parent, "hb", "ew", 0))
    assert ui.cell_heads(client, exp_id, parent, ["lightbox"]) == ["lightbox/H"]
