"""A SLURM job that ended without a result (:func:`mtlpose.sweep.slurm.record_lost`), against a real
sqlite store: its cell's run and its console line say how it ended."""

import json

from mtlpose import runs
from mtlpose.record.store import experiment_id
from mtlpose.sweep import slurm
from mtlpose.sweep.console import status_file


def test_a_lost_job_fails_its_running_cell_and_writes_its_line(tmp_path, store):
    uri, client = store
    exp_id = experiment_id(client, "lost")
    parent = client.create_run(exp_id).info.run_id
    cell = client.create_run(exp_id, tags={runs.PARENT: parent}).info.run_id
    other = client.create_run(exp_id, tags={runs.PARENT: "another launch"}).info.run_id
    sweep = tmp_path / "sweep"
    for num, run_id in ((0, cell), (1, other)):
        folder = sweep / f"{num}-ph-ew-s{num}"
        folder.mkdir(parents=True)
        (folder / runs.RUN_ID_FILE).write_text(run_id)

    def lost(num):
        overrides = ["tasks=ph", f"seed={num}", "hydra.job.num=0"]
        return slurm.record_lost(sweep, parent, num, overrides, f"7_{num}", "CANCELLED by 0", "7.log", uri)

    status = lost(0)
    assert status["status"] == "FAILED" and status["name"] == "ph-ew-s0" and status["run_id"] == cell
    assert status["note"].startswith("SLURM job 7_0 ended CANCELLED without a result (its log: 7.log)")
    assert "tasks=ph seed=0" in status["note"] and "hydra." not in status["note"]
    assert json.loads(status_file(sweep, parent, 0).read_text()) == status
    run = client.get_run(cell)
    assert run.info.status == "FAILED" and "ended CANCELLED" in run.data.tags[runs.ERROR]
    assert lost(0) is None  # the line is written: the job's own, or this one, is kept
    lost(1)  # a run that another launch opened is left as it is
    assert client.get_run(other).info.status == "RUNNING"
