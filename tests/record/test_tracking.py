"""Cell identity, reuse of finished cells and failure records, against a real MLflow store."""

import pytest
from omegaconf import OmegaConf

from mtlpose import runs
from mtlpose.paths import task_config
from mtlpose.record import tracking
from mtlpose.record.identity import cell_of
from mtlpose.record.store import RUN_ID_FILE, TrackingUnreachable, check_reachable, client_for, experiment_id
from tests.helpers.stores import empty_store


def _cfg(uri, tmp_path, tasks=("pose", "heatmap"), weighting="ew", seed=0, lr=1e-3, exp="t"):
    return OmegaConf.create(
        {
            "tasks": {t: task_config(t) for t in tasks},
            "weighting": {"_target_": f"w.{weighting}"},
            "seed": seed,
            "model": {"lr": lr},
            "paths": {"root": str(tmp_path), "output_dir": str(tmp_path / "o")},
            "tracking": {"uri": uri, "experiment_name": exp},
        }
    )


def _choices(tasks="ph", weighting="ew"):
    return {"tasks": tasks, "weighting": weighting, "experiment": "quick"}


def test_cell_hash_ignores_paths_and_weighting_of_single_task(tmp_path, store):
    uri, _ = store
    a = cell_of(_cfg(uri, tmp_path), _choices())
    b = cell_of(_cfg(uri, tmp_path / "elsewhere"), _choices())
    assert a.config_hash == b.config_hash
    assert cell_of(_cfg(uri, tmp_path, lr=2e-3), _choices()).config_hash != a.config_hash
    assert (
        cell_of(_cfg(uri, tmp_path, weighting="dwa"), _choices(weighting="dwa")).config_hash != a.config_hash
    )
    p_ew = cell_of(_cfg(uri, tmp_path, tasks=("pose",)), _choices("p"))
    p_dwa = cell_of(_cfg(uri, tmp_path, tasks=("pose",), weighting="dwa"), _choices("p", "dwa"))
    assert p_ew.single_task and p_ew.config_hash == p_dwa.config_hash


def _parent(client, exp_name, sweep_id):
    exp_id = experiment_id(client, exp_name)
    client.create_run(exp_id, tags={"kind": runs.SWEEP_KIND, "sweep_id": sweep_id})
    return exp_id


def test_finished_cell_is_reused_by_a_relaunch(tmp_path, store):
    uri, client = store
    cfg = _cfg(uri, tmp_path, exp="reuse")
    exp_id = _parent(client, "reuse", "s1")
    trained = []
    with tracking.cell_record(client, cfg, _choices(), "s1", swallow_errors=True) as run:
        assert run.skipped is None
        client.log_metric(run.run_id, "test/P/speed_median", 0.25)
        trained.append(run.run_id)
    first = client.get_run(trained[0])
    assert first.info.status == "FINISHED"
    assert first.data.tags["tasks"] == "ph" and first.data.tags["weighting"] == "ew"
    assert (
        first.data.tags["seed"] == "0"
        and first.data.tags["profile"] == "quick"
        and "git_sha" in first.data.tags
    )

    _parent(client, "reuse", "s2")
    with tracking.cell_record(client, cfg, _choices(), "s2", swallow_errors=True) as run:
        assert run.skipped and trained[0] in run.skipped
        reused = client.get_run(run.run_id)
    assert reused.data.tags["reused_from"] == trained[0]
    assert reused.data.metrics["test/P/speed_median"] == 0.25
    assert reused.data.tags["mlflow.parentRunId"] == tracking.find_parent(client, exp_id, "s2")
    # a single-task duplicate inside the same sweep is skipped without another child
    p_cfg = _cfg(uri, tmp_path, tasks=("pose",), exp="reuse")
    with tracking.cell_record(client, p_cfg, _choices("p"), "s2", swallow_errors=True) as run:
        assert run.skipped is None
    with tracking.cell_record(
        client,
        _cfg(uri, tmp_path, tasks=("pose",), weighting="dwa", exp="reuse"),
        _choices("p", "dwa"),
        "s2",
        swallow_errors=True,
    ) as run:
        assert run.skipped == "already run in this sweep"
    parent2 = tracking.find_parent(client, exp_id, "s2")
    assert len(tracking.children(client, exp_id, parent2)) == 2


def test_failure_is_recorded_and_swallowed_in_a_sweep(tmp_path, store):
    uri, client = store
    cfg = _cfg(uri, tmp_path, lr=5.0, exp="fail")
    exp_id = _parent(client, "fail", "s1")
    with tracking.cell_record(client, cfg, _choices(), "s1", swallow_errors=True) as run:
        raise FloatingPointError("loss is NaN at step 3")
    r = client.get_run(run.run_id)
    assert r.info.status == "FAILED" and "loss is NaN" in r.data.tags["error"]
    # a failed cell is not reused: the relaunch trains it again
    assert not tracking.finished_runs(client, exp_id, run.cell.config_hash)
    with pytest.raises(FloatingPointError):
        with tracking.cell_record(client, cfg, _choices(), None, swallow_errors=False):
            raise FloatingPointError("again")


def test_interrupt_marks_killed(tmp_path, store):
    uri, client = store
    with pytest.raises(KeyboardInterrupt):
        with tracking.cell_record(
            client, _cfg(uri, tmp_path, lr=7.0, exp="kill"), _choices(), None, swallow_errors=True
        ) as run:
            raise KeyboardInterrupt
    assert client.get_run(run.run_id).info.status == "KILLED"


def test_unreachable_server_fails_fast():
    import time

    t0 = time.time()
    with pytest.raises(TrackingUnreachable, match="cannot be reached"):
        check_reachable("http://127.0.0.1:9", timeout_s=2)
    assert time.time() - t0 < 5
    with pytest.raises(TrackingUnreachable, match="file store"):
        check_reachable("./mlruns")


def test_a_cell_is_claimed_once_per_sweep_across_processes(tmp_path):
    """Eight processes race for one claim: exactly one wins; another sweep (parent) claims anew."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(8) as pool:
        won = pool.starmap(tracking.claim, [(tmp_path, "parent1", "abc")] * 8)
    assert sum(won) == 1
    assert tracking.claim(tmp_path, "parent2", "abc") and not tracking.claim(tmp_path, "parent2", "abc")


@pytest.fixture(scope="module")
def other_store(tmp_path_factory):
    """A second sqlite store: the one a grid is relaunched into."""
    uri = empty_store(tmp_path_factory.mktemp("mlflow_b") / "mlflow.db")
    return uri, client_for(uri)


def _stale_id(store, tmp_path):
    """The run id a first launch (into ``store``) left in the cell folder."""
    uri, client = store
    run_id = client.create_run(experiment_id(client, "stale")).info.run_id
    path = tmp_path / "o" / "mlflow_run_id.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(run_id)
    return run_id, path


def _relaunched(store, other_store, tmp_path, lr: float, swallow: bool):
    """The cell's record in the relaunch's store (``other_store``), given the run id the first
    launch (into ``store``) left in its folder: (the record, that id, its file)."""
    stale, path = _stale_id(store, tmp_path)
    uri, client = other_store
    cfg = _cfg(uri, tmp_path, lr=lr, exp="stale")
    record = tracking.cell_record(
        client, cfg, _choices(), None, swallow_errors=swallow, resume_run_id=stale, resume_file=path
    )
    return record, stale, path


def test_resume_id_of_another_store_warns_and_opens_a_new_run(tmp_path, store, other_store, caplog):
    uri, client = other_store
    record, stale, path = _relaunched(store, other_store, tmp_path, lr=11.0, swallow=False)
    with record as run:
        assert run.skipped is None and run.run_id != stale
    assert client.get_run(run.run_id).info.status == "FINISHED"
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    warning = next(m for m in warnings if stale in m)
    assert str(path) in warning and uri in warning
    # the first store's run is left alone
    assert store[1].get_run(stale).info.status == "RUNNING"


def _vanish(client, run_id):
    """The store loses the run while the cell trains: recording its end fails."""
    client.delete_run(run_id)


@pytest.mark.parametrize("swallow", [False, True])
def test_a_failure_to_record_failed_never_replaces_the_cells_error(
    tmp_path, store, other_store, swallow, caplog
):
    client = other_store[1]
    record, _, _ = _relaunched(store, other_store, tmp_path, lr=12.0 + swallow, swallow=swallow)
    try:
        with record as run:
            _vanish(client, run.run_id)
            raise FloatingPointError("loss is NaN")
    except FloatingPointError:
        assert not swallow
    else:
        assert swallow
    assert any("could not mark run" in r.getMessage() and "FAILED" in r.getMessage() for r in caplog.records)


def test_a_failure_to_record_killed_still_propagates_the_interrupt(tmp_path, store, other_store):
    client = other_store[1]
    record, _, _ = _relaunched(store, other_store, tmp_path, lr=14.0, swallow=True)
    with pytest.raises(KeyboardInterrupt):
        with record as run:
            _vanish(client, run.run_id)
            raise KeyboardInterrupt


def test_a_stopped_job_started_again_resumes_its_own_claim(tmp_path, store):
    """A SLURM requeue or a Ray retry of job 3 finds the claim it wrote and reopens its KILLED run;
    job 4 of the same sweep with the same cell (a single-task cell under another strategy) does not."""
    uri, client = store
    cfg = _cfg(uri, tmp_path, lr=9.0, exp="requeue")
    exp_id = _parent(client, "requeue", "s1")
    parent = tracking.find_parent(client, exp_id, "s1")
    sweep = {"claim_dir": tmp_path / "sweep", "parent_id": parent, "swallow_errors": True}
    with pytest.raises(KeyboardInterrupt):  # preempted: SIGTERM is an interrupt in the job
        with tracking.cell_record(client, cfg, _choices(), "s1", claimant="job 3", **sweep) as first:
            raise KeyboardInterrupt
    assert client.get_run(first.run_id).info.status == "KILLED"
    with tracking.cell_record(client, cfg, _choices(), "s1", claimant="job 4", **sweep) as other:
        assert other.skipped == "the same cell runs in this sweep under another name"
    with tracking.cell_record(
        client,
        cfg,
        _choices(),
        "s1",
        claimant="job 3",
        resume_run_id=first.run_id,
        resumed_from_epoch=2,
        **sweep,
    ) as again:
        assert again.skipped is None and again.run_id == first.run_id
        assert client.get_run(first.run_id).info.status == "RUNNING"
    run = client.get_run(first.run_id)
    assert run.info.status == "FINISHED" and run.data.tags["resumed_from_epoch"] == "2"
    assert "error" not in run.data.tags


def test_a_resume_point_of_other_code_is_set_aside_not_resumed(tmp_path, store):
    """The interrupted run was trained by other code: its checkpoint is kept aside, renamed, and the
    cell starts over in a new run saying why; under reuse=config it resumes."""
    uri, client = store
    cfg = _cfg(uri, tmp_path, lr=11.0, exp="stale")
    _parent(client, "stale", "s1")
    with pytest.raises(KeyboardInterrupt):
        with tracking.cell_record(client, cfg, _choices(), "s1", swallow_errors=True) as first:
            raise KeyboardInterrupt
    client.set_tag(first.run_id, "code_hash", "0123456789abcdef")  # as another version recorded it
    out = tmp_path / "o"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "last.ckpt").write_bytes(b"a resume point")
    resume = {"resume_run_id": first.run_id, "resume_file": out / RUN_ID_FILE}
    cfg.reuse = {"mode": "config"}
    with tracking.cell_record(client, cfg, _choices(), "s1", swallow_errors=True, **resume) as kept:
        assert kept.run_id == first.run_id and kept.retrained is None
    assert (out / "checkpoints" / "last.ckpt").is_file()
    cfg.reuse = {"mode": "same_code"}
    client.set_terminated(first.run_id, "KILLED")
    with tracking.cell_record(client, cfg, _choices(), "s1", swallow_errors=True, **resume) as fresh:
        assert fresh.run_id != first.run_id
        assert fresh.retrained == f"code changed since the resume point of run {first.run_id}"
    assert not (out / "checkpoints").exists()
    (aside,) = out.glob("checkpoints.other-code-*")
    assert (aside / "last.ckpt").read_bytes() == b"a resume point"
