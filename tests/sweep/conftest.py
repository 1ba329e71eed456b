import pytest


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A real MLflow tracking store (sqlite) shared by a test module; migrations run once."""
    from mtlpose.sweep import tracking

    uri = f"sqlite:///{tmp_path_factory.mktemp('mlflow')}/mlflow.db"
    return uri, tracking.client_for(uri)
