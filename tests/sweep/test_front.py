"""The fixed-weight front: its grid (``sweeps/front.yaml``), the held-fixed twins' weights, and what
the report makes of it, on stores whose answers are known."""

import numpy as np
import pandas as pd
import pytest

from mtlpose import runs
from mtlpose.record import tracking
from mtlpose.record.store import client_for, experiment_id
from mtlpose.sweep import console, front, report
from mtlpose.sweep.report.claims import verdict
from mtlpose.sweep.report.stats import Interval
from tests.helpers.configs import compose_config
from tests.helpers.mlflow_runs import child_run

PH_RATIOS = (1 / 16, 1 / 8, 1 / 4, 1 / 2, 2, 4, 8, 16)
PS_RATIOS = (1 / 64, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2)


def test_the_front_grid_is_the_ph_front_the_scale_of_s_and_the_twins():
    compose_config("train", ["sweep=front"])
    from hydra.core.hydra_config import HydraConfig

    hc = HydraConfig.get()
    jobs = console.grid_jobs(hc.sweeper, [])
    ph = sorted(float(o.split("=")[1]) for j in jobs if "tasks=ph" in j for o in j if "weights.H=" in o)
    ps = sorted(float(o.split("=")[1]) for j in jobs if "tasks=ps" in j for o in j if "weights.S=" in o)
    assert ph == sorted(PH_RATIOS) and 1.0 not in ph  # ratio 1 is the grid's PH-EW: not trained again
    assert ps == sorted(PS_RATIOS) and len(ps) >= 5
    assert sorted(front.twin_jobs(jobs)) == sorted(
        (t, s, 0) for t in ("ph", "phbs") for s in ("rlw", "dwa", "gradnorm")
    )
    assert all("weighting=static" in j for j in jobs) and len(jobs) == 8 + 6 + 6
    assert hc.callbacks.sweep.front is True
    cfg = compose_config("train", ["sweep=front", "tasks=ph", "weighting=static", "weighting.weights.H=0.25"])
    assert cfg.tracking.experiment_name == "quick" and cfg.run_name == "ph-static-s0-H0.25"
    twin = compose_config("train", ["tasks=phbs", "weighting=static", "weighting.of=dwa"])
    assert twin.run_name == "phbs-static-s0-of-dwa"


def test_the_also_products_take_the_command_line_and_add_no_duplicates():
    from hydra_plugins.mtlpose_grid_sweeper.grid_sweeper import expand

    also = [{"tasks": "ps", "weighting": "ew,dwa"}, {"tasks": "p", "weighting": "ew"}]
    jobs = expand({"tasks": "p", "weighting": "ew"}, ["seed=3"], also=also)
    assert jobs == [
        ["tasks=p", "weighting=ew", "seed=3"],
        ["tasks=ps", "weighting=ew", "seed=3"],
        ["tasks=ps", "weighting=dwa", "seed=3"],
    ]  # the third product is the first again: once
    narrowed = expand({"tasks": "p"}, ["weighting=rlw"], also=[{"tasks": "ps", "weighting": "ew"}])
    assert narrowed == [["tasks=p", "weighting=rlw"], ["tasks=ps", "weighting=rlw"]]


def test_worse_at_every_weight_is_judged_by_the_weight_nearest_to_helping():
    assert verdict("worse_every", Interval(-30, -40, -20)) == "reproduced"
    assert verdict("worse_every", Interval(20, 10, 30)) == "contradicted"  # a weight that helps
    assert verdict("worse_every", Interval(0, -5, 5)) == "contradicted"  # equivalent to P alone
    assert verdict("worse_every", Interval(-8, -20, 4)) == "inconclusive"
    assert verdict("worse_every", Interval(-5, -9, -1)) == "reproduced"  # a small harm is a harm


# -- the report on a recorded store -------------------------------------------------------------

GRID = {  # (tasks, strategy): factor on both heads' scores; 2 seeds of REPLICATED give the spread
    ("p", "ew"): 1.0,
    ("ph", "ew"): 1.0,
    ("ps", "ew"): 1.3,
    ("ph", "rlw"): 0.7,  # beats every fixed weighting, and its own weights held fixed
    ("ph", "dwa"): 1.0,  # no better than fixed weights: equal to its twin
    ("ph", "gradnorm"): 1.3,  # worse than the front
    ("phbs", "rlw"): 0.7,
    ("phbs", "dwa"): 1.0,
    ("phbs", "gradnorm"): 1.3,
}


REPLICATED = (("p", "ew"), ("ph", "ew"), ("ph", "rlw"), ("ph", "dwa"), ("phbs", "dwa"))


class _Scores:
    """Per-image scores: one image difficulty shared by every cell, times the cell's factor, a seed
    shift of 0.5 % and per-image noise of 1 % (every effect here is far outside the noise, and an
    equal cell's interval within the margin even at the quantile of a pick among 9)."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)
        self.difficulty = self.rng.lognormal(-1.5, 0.5, 80)

    def cell(self, tasks: str, factor: float) -> tuple[dict, dict]:
        metrics, per_image = {}, {}
        for head in ("P", "H"):
            if head.lower() in tasks:
                x = self.difficulty * factor * np.exp(self.rng.normal(0, 0.005))
                x = x * self.rng.lognormal(0, 0.01, x.size)
                per_image[f"{head}/speed"] = x
                metrics[runs.test_key(head)] = float(np.median(x))
                metrics[runs.test_key(head, "speed_iqr")] = 0.1
        return metrics, per_image


def _grid(client, exp_id, scores) -> str:
    tags = {
        runs.KIND: runs.SWEEP_KIND,
        runs.SWEEP_ID: "grid",
        runs.grid_tag(runs.WEIGHTING): "ew,rlw,dwa,gradnorm",
    }
    parent = client.create_run(exp_id, tags=tags).info.run_id
    for (tasks, w), f in GRID.items():
        for seed in (0, 1) if (tasks, w) in REPLICATED else (0,):
            metrics, per_image = scores.cell(tasks, f)
            child_run(client, exp_id, parent, tasks, w, seed, metrics, per_image=per_image)
    return parent


def _front(client, exp_id, scores, grid, ps_factor) -> None:
    """The front launch's cells, under a parent of its own (kind front)."""
    tags = {runs.KIND: runs.FRONT_KIND, runs.SWEEP_ID: "front", runs.FRONT_OF: grid}
    parent = client.create_run(exp_id, tags=tags).info.run_id

    def add(tasks, weights, factor, **more):
        metrics, per_image = scores.cell(tasks, factor)
        fixed = runs.format_weights(weights)
        tags = {runs.FIXED_WEIGHTS: fixed, runs.CONFIG_HASH: f"{tasks}-{fixed}-{more}", **more}
        child_run(client, exp_id, parent, tasks, "static", 0, metrics, per_image=per_image, tags=tags)

    for r in PH_RATIOS:
        add("ph", {"P": 1.0, "H": r}, 1.0)
    for r in PS_RATIOS:
        add("ps", {"P": 1.0, "S": r}, ps_factor(r))
    for tasks in ("ph", "phbs"):
        for s in ("rlw", "dwa", "gradnorm"):
            add(tasks, {c: 0.5 for c in tasks.upper()}, 1.0, **{runs.HELD_OF: s, runs.HELD_FROM: "run"})


def _report(client, exp_id, parent, out):
    report.build(client, exp_id, parent, out, log_to_parent=False)
    return pd.read_csv(out / "claims.csv").set_index("claim")


def test_the_front_in_the_report_says_which_strategy_buys_what(store, tmp_path):
    _, client = store
    exp_id = experiment_id(client, "front-known")
    scores = _Scores()
    grid = _grid(client, exp_id, scores)
    before = _report(client, exp_id, grid, tmp_path / "before")
    assert not (tmp_path / "before" / "front.csv").exists()
    assert not before.index.str.contains("fixed weight").any()
    _front(client, exp_id, scores, grid, ps_factor=lambda r: 1.3)
    assert tracking.latest_parent(client, exp_id) == grid  # a front launch is not the latest sweep
    claims = _report(client, exp_id, grid, tmp_path / "after")
    # the grid's own claims do not change with a front beside them
    pd.testing.assert_frame_equal(claims.loc[before.index], before)
    fixed = claims[claims.index.str.contains("fixed weight")]
    v = fixed.verdict.to_dict()
    assert v["RLW beats every fixed weighting of PH (P; fixed weight front)"] == "reproduced"
    assert v["RLW beats every fixed weighting of PH (H; fixed weight front)"] == "reproduced"
    assert v["GRADNORM beats every fixed weighting of PH (P; fixed weight front)"] == "contradicted"
    assert v["DWA beats every fixed weighting of PH (P; fixed weight front)"] != "reproduced"
    assert v["RLW gains nothing over its own weights held fixed (fixed weight twin)"] == "contradicted"
    assert v["DWA gains nothing over its own weights held fixed (fixed weight twin)"] == "reproduced"
    assert v["GRADNORM gains nothing over its own weights held fixed (fixed weight twin)"] == "contradicted"
    s_row = fixed.loc["S hurts P at every fixed weight (fixed weight front)"]
    assert s_row.verdict == "reproduced" and s_row.effect == pytest.approx(-30.0, abs=3.0)
    rlw = fixed.loc["RLW beats every fixed weighting of PH (P; fixed weight front)"]
    assert rlw.effect == pytest.approx(30.0, abs=3.0) and "best of 9 fixed weightings" in rlw.evidence
    assert "Bonferroni" in rlw.evidence
    # the pick of the best of 9 is paid for: a wider interval than one comparison's
    dwa_twin = fixed.loc["DWA gains nothing over its own weights held fixed (fixed weight twin)"]
    assert abs(dwa_twin.effect) < 3.0
    table = pd.read_csv(tmp_path / "after" / "front.csv")
    assert len(table) == 9 + 7 + 6
    ph = table[table.part == "PH front"].sort_values("ratio")
    assert list(ph.ratio) == sorted([*PH_RATIOS, 1.0]) and (ph.weights == "EW (all 1)").sum() == 1
    assert (table.part == "held fixed").sum() == 6 and set(table.copies) >= {"PH-RLW", "PHBS-GRADNORM"}
    assert table.P_median.notna().all() and table[table.config == "PS"].H_median.isna().all()
    assert (tmp_path / "after" / "fig_front.png").stat().st_size > 0
    md = (tmp_path / "after" / "report.md").read_text()
    assert "## The fixed-weight front" in md and "fig_front.png" in md


def test_one_weight_of_s_that_leaves_p_alone_contradicts_s_hurts_p_at_every_weight(store, tmp_path):
    _, client = store
    exp_id = experiment_id(client, "front-light-s")
    scores = _Scores()
    grid = _grid(client, exp_id, scores)
    _front(client, exp_id, scores, grid, ps_factor=lambda r: 1.0 if r < 0.02 else 1.3)
    row = _report(client, exp_id, grid, tmp_path).loc["S hurts P at every fixed weight (fixed weight front)"]
    assert row.verdict == "contradicted" and abs(row.effect) < 3.0
    assert "w_S/w_P = 0.015625, the one that decides" in row.evidence


def test_a_front_launch_stops_naming_the_grid_cells_it_lacks(store):
    _, client = store
    exp_id = experiment_id(client, "front-missing")
    cfg = compose_config("train", ["sweep=front", "tracking.experiment_name=front-missing"])
    from hydra.core.hydra_config import HydraConfig

    jobs = console.grid_jobs(HydraConfig.get().sweeper, [])
    with pytest.raises(ValueError, match="has none: run the grid first"):
        front.grid_parent(client, exp_id, "front-missing")
    parent = _grid(client, exp_id, _Scores())
    client.delete_run(
        next(
            r.info.run_id
            for r in tracking.children(client, exp_id, parent)
            if r.data.tags[runs.TASKS] == "phbs"
            and r.data.tags[runs.WEIGHTING] == "dwa"
            and r.data.tags[runs.SEED] == "0"
        )
    )
    from mtlpose.sweep.launch_hooks import SweepCallback

    with pytest.raises(ValueError, match=r"has not FINISHED: phbs-dwa-s0; train them first"):
        SweepCallback._front_of(client, exp_id, cfg, jobs)


def test_a_twin_holds_the_mean_weights_of_the_cell_that_trained(store, monkeypatch):
    uri, client = store
    exp_id = experiment_id(client, "front-twin")
    tags = {runs.KIND: runs.SWEEP_KIND, runs.SWEEP_ID: "old"}
    first = client.create_run(exp_id, tags=tags).info.run_id
    trained = child_run(client, exp_id, first, "ph", "rlw", 0, {})
    for epoch, (p, h) in enumerate([(0.30, 0.70), (0.50, 0.50), (0.61, 0.39)]):
        client.log_metric(trained, runs.weight_key("P"), p, step=epoch)
        client.log_metric(trained, runs.weight_key("H"), h, step=epoch)
    child_run(client, exp_id, first, "ph", "rlw", 0, {}, tags={runs.STOP_AFTER: "0.34"})  # a check cell
    # the grid relaunched: its cell reused from the run that trained
    later = client.create_run(exp_id, tags={**tags, runs.SWEEP_ID: "new"}).info.run_id
    child_run(client, exp_id, later, "ph", "rlw", 0, {}, tags={runs.REUSED_FROM: trained})
    monkeypatch.delenv(runs.FRONT_ENV, raising=False)
    overrides = [f"tracking.uri={uri}", "tracking.experiment_name=front-twin", "tasks=ph", "weighting=static"]
    cfg = compose_config("train", [*overrides, "weighting.of=rlw"])
    front.hold(client, cfg, "ph")
    assert cfg.weighting.source == trained
    assert cfg.weighting.weights.P == pytest.approx(0.47) and cfg.weighting.weights.H == pytest.approx(0.53)
    assert cfg.weighting.weights.B == 1.0  # not a task of the cell: as the yaml gives it
    missing = compose_config("train", [*overrides, "weighting.of=dwa"])
    with pytest.raises(ValueError, match=r"no FINISHED ph-dwa-s0 cell.*tasks=ph weighting=dwa"):
        front.hold(client, missing, "ph")
    monkeypatch.setenv(runs.FRONT_ENV, first)  # a front launch names its grid sweep: the older one here
    again = compose_config("train", [*overrides, "weighting.of=rlw"])
    front.hold(client, again, "ph")
    assert again.weighting.source == trained


TINY_FRONT = """# @package _global_
defaults:
  - front
  - _self_
hydra:
  sweeper:
    params: {tasks: ph, weighting: static, weighting.weights.H: "4"}
    also:
      - {tasks: ph, weighting: static, weighting.of: rlw}
"""


@pytest.mark.integration
@pytest.mark.slow
def test_a_front_launch_adds_to_the_grid_and_its_report(toy, tmp_path):
    """The real launches: a grid (PH-EW, PH-RLW), then a front of one fixed weight and RLW's twin,
    whose weights are RLW's logged mean; the grid stays the experiment's latest sweep and its report
    gains the front; a relaunch reuses both cells (a front without its grid's cells is refused before
    any job: the tests above)."""
    from tests.helpers.stores import empty_store
    from tests.helpers.sweeps import launch

    uri = empty_store(tmp_path / "mlflow.db")
    client = client_for(uri)
    data = f"data.root={toy['masks']}"
    launch(tmp_path / "grid", uri, "tasks=ph", "weighting=ew,rlw", data)
    exp_id = experiment_id(client, "it")
    grid = tracking.latest_parent(client, exp_id)
    rlw = next(r for r in tracking.children(client, exp_id, grid) if r.data.tags[runs.WEIGHTING] == "rlw")
    conf = tmp_path / "conf" / "sweep"
    conf.mkdir(parents=True)
    (conf / "front_tiny.yaml").write_text(TINY_FRONT)
    search = f"hydra.searchpath=[file://{tmp_path / 'conf'}]"
    log = launch(tmp_path / "front", uri, data, search, grid="front_tiny")
    assert "2 jobs" in log and "ph-static-s0-H4" in log and "ph-static-s0-of-rlw" in log, log[-3000:]
    assert tracking.latest_parent(client, exp_id) == grid  # the front adds to the grid
    (own,) = client.search_runs([exp_id], f"tags.{runs.KIND} = '{runs.FRONT_KIND}'")
    assert own.data.tags[runs.FRONT_OF] == grid and own.info.status == "FINISHED"
    cells = {r.data.tags[runs.RUN_NAME]: r for r in tracking.children(client, exp_id, own.info.run_id)}
    twin = cells["ph-static-s0-of-rlw"]
    assert twin.info.status == "FINISHED" and twin.data.tags[runs.HELD_FROM] == rlw.info.run_id
    held = runs.read_weights(twin.data.tags[runs.FIXED_WEIGHTS])
    for code in ("P", "H"):
        history = client.get_metric_history(rlw.info.run_id, runs.weight_key(code))
        mean = sum(m.value for m in history) / len(history)
        assert held[code] == pytest.approx(mean, rel=1e-3)
        assert twin.data.metrics[runs.weight_key(code)] == pytest.approx(held[code], rel=1e-6)
    assert runs.read_weights(cells["ph-static-s0-H4"].data.tags[runs.FIXED_WEIGHTS]) == {"P": 1.0, "H": 4.0}
    table = pd.read_csv(tmp_path / "front" / "report" / "front.csv")
    assert sorted(table.weights) == sorted(["EW (all 1)", "P=1,H=4", runs.format_weights(held)])
    claims = pd.read_csv(tmp_path / "front" / "report" / "claims.csv")
    assert claims.claim.str.contains("RLW gains nothing over its own weights held fixed").any()
    logged = {a.path for a in client.list_artifacts(grid, "report")}
    assert "report/front.csv" in logged  # the grid's report, on the grid's parent run

    log = launch(tmp_path / "again", uri, data, search, grid="front_tiny")
    assert "Epoch 0" not in log and log.count("reused") >= 2, log[-3000:]
