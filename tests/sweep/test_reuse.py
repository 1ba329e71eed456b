"""A relaunch reuses only what the same code trained on the same data (``reuse=same_code``), or
what the config alone names (``reuse=config``), or nothing (``reuse=never``)."""

import shutil

import pytest

from mtlpose.data.format import fingerprint
from mtlpose.data.toy import write_toy_dataset
from mtlpose.record.identity import code_hash
from mtlpose.record.store import client_for
from tests.helpers.stores import empty_store
from tests.helpers.sweeps import launch, sweep_runs


def test_the_code_hash_follows_every_source_file_and_nothing_else(tmp_path):
    import mtlpose

    pkg = tmp_path / "mtlpose"
    shutil.copytree(mtlpose.__path__[0], pkg, ignore=shutil.ignore_patterns("__pycache__"))
    before = code_hash.__wrapped__(pkg)
    assert code_hash.__wrapped__(pkg) == before == code_hash()  # the copy is the running code
    (pkg / "notes.txt").write_text("not code")
    assert code_hash.__wrapped__(pkg) == before
    ew = pkg / "weighting" / "ew.py"
    ew.write_text(ew.read_text() + "\n# a comment is a change too: reuse=config is for those\n")
    assert code_hash.__wrapped__(pkg) != before


def test_the_data_fingerprint_follows_labels_and_settings_not_times(tmp_path):
    root = write_toy_dataset(tmp_path / "d")
    first = fingerprint(root)
    assert len(first) == 16 and fingerprint(root) == first
    (root / "train.json").touch()  # a new time, the same content
    assert fingerprint(root) == first
    write_toy_dataset(tmp_path / "d", seed=1)  # re-rendered in place with other poses
    assert fingerprint(root) != first
    (tmp_path / "empty").mkdir()
    assert fingerprint(tmp_path / "empty") == ""  # not a dataset


def test_reuse_option_is_checked_at_composition(make_cfg):
    with pytest.raises(Exception, match="(?s)reuse.*config.*never.*same_code"):
        make_cfg(["reuse=sometimes"])
    assert make_cfg([]).reuse.mode == "same_code"


@pytest.mark.integration
@pytest.mark.slow
def test_a_relaunch_trains_again_what_other_code_or_data_trained(tmp_path):
    """One cell, launched five times into one store: after the code that trained it changed (its
    run's code hash, as another commit writes it) and after a re-render (trained again, the reason
    on the console); under reuse=config (reused though the data changed) and reuse=never (trained)."""
    data = write_toy_dataset(tmp_path / "data")
    uri = empty_store(tmp_path / "mlflow.db")
    client = client_for(uri)
    cell = ("tasks=h", "weighting=ew", f"data.root={data}")

    def run(name, *extra):
        log = launch(tmp_path / name, uri, *cell, *extra)
        (r,) = sweep_runs(client, name)[1].values()
        return log, r

    _, first = run("a")
    assert first.data.tags["code_hash"] == code_hash() and first.data.tags["data_hash"] == fingerprint(data)
    # (a relaunch of unchanged code on unchanged data reuses: tests/sweep/test_sweep.py's grid)
    client.set_tag(first.info.run_id, "code_hash", "0123456789abcdef")  # as another version recorded it
    log, other_code = run("c")
    assert "reused_from" not in other_code.data.tags and other_code.info.status == "FINISHED"
    assert f"trained again: code changed since run {first.info.run_id}" in log, log[-2000:]
    write_toy_dataset(data, seed=1)  # re-rendered in place
    log, other_data = run("d")
    assert "reused_from" not in other_data.data.tags
    assert f"trained again: data changed since run {other_code.info.run_id}" in log, log[-2000:]
    write_toy_dataset(data, seed=2)  # and again: reuse=config reuses what the seed-1 data trained
    log, by_config = run("e", "reuse=config")
    assert by_config.data.tags["reused_from"] == other_data.info.run_id  # the newest of the config
    assert "data changed; reuse=config" in log
    log, never = run("f", "reuse=never")
    assert "reused_from" not in never.data.tags and "trained again: reuse=never" in log
