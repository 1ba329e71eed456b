"""The MLflow store a run opens: what the store module reads of MLflow without asking it."""


def test_the_schema_head_read_from_the_migration_scripts_is_mlflows():
    from mlflow.store.db.utils import _get_latest_schema_revision

    from mtlpose.record.store import _schema_head

    assert _schema_head.__wrapped__() == _get_latest_schema_revision()
