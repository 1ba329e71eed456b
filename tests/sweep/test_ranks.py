"""One cell on several ranks that the launcher starts (SLURM's tasks; here submitit's local executor
with two tasks, gloo on the CPU): rank 0 owns the cell's run, the other trains under it."""

import csv
import threading

import pytest

from mtlpose.data.format import read_split
from mtlpose.record.store import client_for, experiment_id
from mtlpose.sweep.ranks import Ranks
from tests.helpers.stores import empty_store
from tests.helpers.sweeps import launch, sweep_runs


def test_a_follower_trains_under_the_decision_of_its_own_attempt_only(tmp_path):
    """A requeued job's follower ignores what rank 0 announced at the previous start."""
    Ranks(0, 2, attempt="7:0").announce(tmp_path, "old-run")
    follower = Ranks(1, 2, attempt="7:1")
    with pytest.raises(TimeoutError, match="rank 0 announced nothing"):
        follower.wait(tmp_path, timeout_s=0.3, poll_s=0.05)
    lead = Ranks(0, 2, attempt="7:1")
    threading.Timer(0.2, lead.announce, (tmp_path, "new-run")).start()
    assert follower.wait(tmp_path, timeout_s=5, poll_s=0.05) == "new-run"
    lead.announce(tmp_path, None)  # once per attempt: the later "nothing to train" of the lead's exit
    assert follower.wait(tmp_path, timeout_s=1, poll_s=0.05) == "new-run"
    assert Ranks(0, 2, attempt="8:0").announce(tmp_path, None) is None
    assert Ranks(1, 2, attempt="8:0").wait(tmp_path, timeout_s=1) is None  # nothing to train


@pytest.mark.integration
@pytest.mark.slow
def test_two_launcher_tasks_train_one_cell_with_one_run(toy_root, tmp_path):
    uri = empty_store(tmp_path / "mlflow.db")
    launch(
        tmp_path / "s",
        uri,
        "tasks=ph",
        "weighting=ew",
        f"data.root={toy_root}",
        "hydra/launcher=submitit_local_test",
        "hydra.launcher.tasks_per_node=2",
        "trainer.devices=2",
        "trainer.strategy=ddp",
        "trainer.accelerator=cpu",
        "++trainer.limit_train_batches=1.0",
    )
    client = client_for(uri)
    _, kids = sweep_runs(client, "s")
    exp = experiment_id(client, "it")
    assert len(client.search_runs([exp], max_results=50)) == 2  # the parent and one cell: no rank's own
    (cell,) = kids.values()
    assert cell.info.status == "FINISHED", cell.data.tags.get("error")
    assert cell.data.params["world_size"] == "2" and cell.data.params["batch_per_rank"] == "2"
    # the global batch of 4: one process's steps an epoch
    assert cell.data.metrics["train/steps"] == len(read_split(toy_root, "train")) // 4
    (job,) = [p for p in (tmp_path / "s").iterdir() if (p / "test_per_image.csv").is_file()]
    rows = list(csv.DictReader((job / "test_per_image.csv").open()))
    names = [r["filename"] for r in rows]
    assert len(names) == len(set(names)) == len(read_split(toy_root, "test"))  # every image once
