"""The MLflow store a run opens: what the store module reads of MLflow without asking it."""


def test_the_schema_head_read_from_the_migration_scripts_is_mlflows():
    from mlflow.store.db.utils import _get_latest_schema_revision

    from mtlpose.record.store import _schema_head

    assert _schema_head.__wrapped__() == _get_latest_schema_revision()


def test_a_new_store_is_created_without_mlflows_console_chatter(tmp_path):
    """MLflow prints "Creating initial MLflow database tables..." as it migrates a new database; the
    sweep's console (a fresh process creating the store, as `make sweep` on a clone) shows none."""
    import subprocess
    import sys

    code = f"from mtlpose.record.store import client_for; client_for('sqlite:///{tmp_path}/m.db')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "m.db").is_file()
    assert "database tables" not in out.stdout + out.stderr, out.stderr[-2000:]


def test_a_process_has_one_client_of_a_store_and_a_removed_file_is_made_again(tmp_path):
    from mtlpose.record.store import client_for

    uri = f"sqlite:///{tmp_path}/m.db"
    client = client_for(uri)
    assert client_for(uri) is client
    assert client_for(f"sqlite:///{tmp_path}/n.db") is not client  # another store, another client
    (tmp_path / "m.db").unlink()
    again = client_for(uri)
    assert again is not client and (tmp_path / "m.db").is_file()
    assert again.search_experiments()  # migrated: MLflow's Default experiment is there
