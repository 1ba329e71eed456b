import pytest

from tests.stores import empty_store


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A real MLflow tracking store (sqlite) shared by a test module; migrations run once."""
    from mtlpose.sweep import tracking

    uri = empty_store(tmp_path_factory.mktemp("mlflow") / "mlflow.db")
    return uri, tracking.client_for(uri)


@pytest.fixture(scope="session")
def mlflow_server(tmp_path_factory):
    """A real ``mlflow server`` on 127.0.0.1 (free port); its whole process group is stopped after."""
    import os
    import signal
    import socket
    import subprocess
    import sys
    import time
    import urllib.request

    tmp = tmp_path_factory.mktemp("mlflow_server")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mlflow",
            "server",
            "--backend-store-uri",
            f"sqlite:///{tmp}/mlflow.db",
            "--artifacts-destination",
            str(tmp / "artifacts"),
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
        ],
        env=env,
        start_new_session=True,
        stdout=open(tmp / "server.log", "w"),
        stderr=subprocess.STDOUT,
    )
    uri = f"http://127.0.0.1:{port}"
    deadline = time.time() + 120
    try:
        while True:
            try:
                with urllib.request.urlopen(uri + "/health", timeout=2) as r:
                    if r.read().strip() == b"OK":
                        break
            except OSError:
                pass
            if proc.poll() is not None or time.time() > deadline:
                raise RuntimeError(f"mlflow server did not start: {(tmp / 'server.log').read_text()[-2000:]}")
            time.sleep(0.5)
        yield uri
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    """Two toy datasets a test module's sweeps train on: with masks (``masks``) and without (``nomasks``)."""
    from mtlpose.data.toy import write_toy_dataset

    base = tmp_path_factory.mktemp("sweepdata")
    return {
        "masks": write_toy_dataset(base / "masks"),
        "nomasks": write_toy_dataset(base / "nomasks", masks=False),
    }


@pytest.fixture(scope="session")
def shared_server(tmp_path_factory):
    """The shared tracking server of docs/clusters.md (basic authentication, run store and users on
    a PostgreSQL this fixture starts): a :class:`tests.helpers.tracking_server.SharedServer`; the
    server and the database are stopped after. Skipped, naming what is missing, without PostgreSQL."""
    from tests.helpers import postgres, tracking_server

    why = postgres.missing()
    if why:
        pytest.skip(why)
    with postgres.Postgres() as pg:
        server, proc = tracking_server.serve(tmp_path_factory.mktemp("shared_server"), pg)
        try:
            yield server
        finally:
            tracking_server.stop(proc)
