"""run_cell in process (a fake training): resume ids of another store, and error paths that must not
raise in place of the cell's error or end the sweep."""

import json
import logging
from pathlib import Path

import pytest

from mtlpose.record.store import RUN_ID_FILE, client_for, experiment_id
from mtlpose.runs import SWEEP_ENV
from mtlpose.sweep import job
from mtlpose.sweep.console import CELLS_DIR
from tests.helpers.configs import compose_config
from tests.helpers.stores import empty_store


@pytest.fixture
def job_cfg(monkeypatch, tmp_path):
    """Factory: the composed train config of one cell (a single run, or job 0 of a multirun)."""
    monkeypatch.setattr(job, "quiet_console", lambda: None)  # keep the test process's logging
    monkeypatch.delenv(SWEEP_ENV, raising=False)

    def make(uri, *, multirun, out=tmp_path / "cell", seed=0):
        mode = ["hydra.mode=MULTIRUN", "hydra.job.num=0"] if multirun else ["hydra.mode=RUN"]
        return compose_config(
            "train",
            [
                *mode,
                f"hydra.sweep.dir={tmp_path / 'sweep'}",
                f"paths.output_dir={out}",
                f"tracking.uri={uri}",
                "tracking.experiment_name=jobs",
                f"seed={seed}",
            ],
        )

    return make


@pytest.fixture
def stores(tmp_path):
    """Two sqlite stores: the first launch's and the relaunch's."""
    return [empty_store(tmp_path / name / "mlflow.db") for name in ("a", "b")]


def _interrupted_cell(out: Path, uri: str) -> str:
    """A cell folder as an interrupted training leaves it: a checkpoint and the id of its run in ``uri``."""
    client = client_for(uri)
    run_id = client.create_run(experiment_id(client, "jobs")).info.run_id
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "last.ckpt").write_bytes(b"")
    (out / RUN_ID_FILE).write_text(run_id)
    return run_id


@pytest.mark.parametrize("multirun", [True, False])
def test_relaunch_into_another_store_trains_in_a_new_run(job_cfg, stores, tmp_path, multirun, caplog):
    out = tmp_path / "cell"
    stale = _interrupted_cell(out, stores[0])
    cfg = job_cfg(stores[1], multirun=multirun)
    seen = []

    def fake_train(cfg, run_id, client):
        seen.append((run_id, (out / RUN_ID_FILE).read_text()))
        return {"test/P/speed_median": 0.5}

    with caplog.at_level(logging.WARNING):
        assert job.run_cell(cfg, fake_train) == 0.5
    ((run_id, in_file),) = seen
    assert run_id != stale and in_file == run_id  # training resumes into the new run
    assert client_for(stores[1]).get_run(run_id).info.status == "FINISHED"
    warning = next(r.getMessage() for r in caplog.records if stale in r.getMessage())
    assert str(out / RUN_ID_FILE) in warning and stores[1] in warning
    if multirun:
        status = json.loads((tmp_path / "sweep" / CELLS_DIR / "0.json").read_text())
        assert status["status"] == "FINISHED" and status["run_id"] == run_id


def _failing_train(uri):
    def train(cfg, run_id, client):
        client.delete_run(run_id)  # the store loses the run: recording FAILED fails
        raise FloatingPointError("loss is NaN")

    return train


def test_single_run_raises_the_cells_own_error_when_recording_fails(job_cfg, stores):
    cfg = job_cfg(stores[1], multirun=False, seed=1)
    with pytest.raises(FloatingPointError, match="loss is NaN"):
        job.run_cell(cfg, _failing_train(stores[1]))


def test_multirun_cell_fails_quietly_when_recording_and_status_file_fail(job_cfg, stores, tmp_path, caplog):
    cfg = job_cfg(stores[1], multirun=True, seed=2)
    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / CELLS_DIR).write_text("")  # a file where the status folder goes: writes fail
    assert job.run_cell(cfg, _failing_train(stores[1])) is None
    messages = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert any("could not mark run" in m for m in messages)
    assert any("could not write the cell status file" in m for m in messages)


@pytest.mark.parametrize("multirun", [True, False])
def test_a_finished_cell_started_again_in_its_folder_is_reused_not_retrained(
    job_cfg, stores, tmp_path, multirun
):
    """A FINISHED run deletes its resume checkpoint; started again in the same folder (the id file
    still there) it is found by its config and reused, never trained again from scratch."""
    out = tmp_path / "cell"
    cfg = job_cfg(stores[0], multirun=multirun)
    assert job.run_cell(cfg, lambda cfg, run_id, client: {"test/P/speed_median": 0.5}) == 0.5
    assert (out / RUN_ID_FILE).is_file() and not (out / "checkpoints").exists()

    def must_not_train(cfg, run_id, client):
        raise AssertionError("a finished cell was trained again")

    job.run_cell(job_cfg(stores[0], multirun=multirun), must_not_train)
    client = client_for(stores[0])
    runs = client.search_runs([experiment_id(client, "jobs")])
    assert sorted(r.info.status for r in runs) == ["FINISHED", "FINISHED"]
    assert sum("reused_from" in r.data.tags for r in runs) == 1


def test_a_job_opens_one_mlflow_client_and_hands_it_to_the_training(job_cfg, stores, tmp_path, monkeypatch):
    """The job's record, its training and its FAILED status line share the one client of the store."""
    from mlflow.tracking import MlflowClient

    from mtlpose.record import store

    made = []
    init = MlflowClient.__init__

    def counting(self, *args, **kwargs):
        made.append(self)
        init(self, *args, **kwargs)

    monkeypatch.setattr(store, "_clients", {})  # as in a new process
    monkeypatch.setattr(MlflowClient, "__init__", counting)
    handed = []

    def train(cfg, run_id, client):
        handed.append(client)
        client.log_metric(run_id, "train/loss", 1.0)
        raise FloatingPointError("loss is NaN at step 3")

    cfg = job_cfg(stores[0], multirun=True, seed=3)
    assert job.run_cell(cfg, train) is None
    assert len(made) == 1 and handed == made
    status = json.loads((tmp_path / "sweep" / CELLS_DIR / "0.json").read_text())
    assert status["status"] == "FAILED" and "loss is NaN at step 3" in status["note"]
    assert store.client_for(stores[0]) is made[0]


def test_an_interrupt_during_a_store_write_is_raised_when_the_write_is_done(tmp_path):
    """The job's SIGTERM handler: immediate outside a write; inside one (a metric logged by the run's
    logger) the write completes first, and the interrupt follows it. A KeyboardInterrupt inside a
    sqlite write would leave the connection holding the lock that the cell's KILLED record needs."""
    import os
    import signal

    from mtlpose.record.store import uninterrupted
    from mtlpose.training.callbacks import RunLogger

    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)}
    try:
        signal.signal(signal.SIGTERM, job._sigterm_as_interrupt)
        with pytest.raises(KeyboardInterrupt, match="signal 15"):
            os.kill(os.getpid(), signal.SIGTERM)
            pytest.fail("the interrupt outside a write was not raised at once")
        signal.signal(signal.SIGTERM, job._sigterm_as_interrupt)
        done = []
        with pytest.raises(KeyboardInterrupt, match="signal 15"):
            with uninterrupted():
                os.kill(os.getpid(), signal.SIGTERM)
                done.append("rest of the write")
        assert done == ["rest of the write"]

        uri = empty_store(tmp_path / "mlflow.db")
        logger = RunLogger(experiment_name="it", tracking_uri=uri)
        real = logger.experiment.log_batch

        def log_batch(*args, **kwargs):  # the signal arrives in the middle of the store's write
            os.kill(os.getpid(), signal.SIGTERM)
            real(*args, **kwargs)
            done.append("logged")

        logger.experiment.log_batch = log_batch
        signal.signal(signal.SIGTERM, job._sigterm_as_interrupt)
        with pytest.raises(KeyboardInterrupt):
            logger.log_metrics({"train/loss": 1.0}, step=0)
        assert done[-1] == "logged"
        history = client_for(uri).get_metric_history(logger.run_id, "train/loss")
        assert [m.value for m in history] == [1.0]
    finally:
        for s, h in old.items():
            signal.signal(s, h)
