"""A tracking server that refuses the sweep fails it before any training, naming what to set."""

import http.server
import os
import socket
import subprocess
import sys
import threading
import time

import pytest

from mtlpose.record.store import TrackingUnreachable, check_reachable, client_for, experiment_id
from tests.helpers.processes import session_processes
from tests.helpers.sweeps import TINY, TRAIN


class _Refusing(http.server.BaseHTTPRequestHandler):
    """Answers ``/health`` as MLflow does and refuses every API call with ``code`` and ``body``."""

    code, body = 403, b"Forbidden"

    def do_GET(self):
        ok = self.path == "/health"
        self.send_response(200 if ok else self.code)
        self.end_headers()
        self.wfile.write(b"OK" if ok else self.body)

    do_POST = do_GET

    def log_message(self, *args):
        pass


@pytest.fixture
def refusing():
    """A server answering ``/health`` but refusing the API: yields ``serve(code, body) -> uri``."""
    servers = []

    def serve(code: int, body: bytes) -> str:
        handler = type("H", (_Refusing,), {"code": code, "body": body})
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        servers.append(server)
        return f"http://127.0.0.1:{server.server_address[1]}"

    yield serve
    for s in servers:
        s.shutdown()


def test_a_server_that_answers_health_but_refuses_the_api_is_unreachable(refusing):
    credentials = refusing(401, b"You are not authenticated.")
    with pytest.raises(TrackingUnreachable, match="HTTP 401.*MLFLOW_TRACKING_USERNAME"):
        check_reachable(credentials)
    hosts = refusing(403, b"Invalid Host header - possible DNS rebinding attack detected")
    with pytest.raises(TrackingUnreachable, match="HTTP 403.*--allowed-hosts naming '127.0.0.1'"):
        check_reachable(hosts)


@pytest.mark.slow  # starts a real mlflow server twice
def test_a_cell_that_starts_while_the_server_restarts_waits_for_it():
    """The launch's check fails fast; a cell's (``wait_s``) waits for a server that comes back, and
    still fails at once on a refusal."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    uri = f"http://127.0.0.1:{port}"
    with pytest.raises(TrackingUnreachable, match="cannot be reached"):
        check_reachable(uri, timeout_s=1)
    handler = type("H", (_Refusing,), {"code": 404, "body": b'{"error_code": "RESOURCE_DOES_NOT_EXIST"}'})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", port), handler, bind_and_activate=False)

    def back():
        server.allow_reuse_address = True
        server.server_bind()
        server.server_activate()
        server.serve_forever()

    threading.Timer(2.0, back).start()
    t0 = time.time()
    try:
        check_reachable(uri, timeout_s=1, wait_s=60)
        assert 1.5 < time.time() - t0 < 30
    finally:
        server.shutdown()


def _failed_setup(tmp_path, uri) -> tuple[str, float]:
    """A launch whose setup fails: its console, its wall seconds; no job folder, no process left."""
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    env.pop("MTLPOSE_SWEEP_ID", None)
    t0 = time.time()
    proc = subprocess.Popen(
        [TRAIN, "-m", "sweep=quick", f"hydra.sweep.dir={tmp_path / 's'}", "tasks=h,ph", "weighting=ew",
         "tracking.experiment_name=it", f"data.root={tmp_path}", *TINY],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    out, _ = proc.communicate(timeout=120)
    wall = time.time() - t0
    assert proc.returncode != 0 and "the sweep cannot start (no job was launched)" in out, out
    assert "Traceback" not in out and out.count("the sweep cannot start") == 1, out
    assert not list((tmp_path / "s").glob("*/train.log")) and not session_processes(proc.pid)
    return out, wall


@pytest.mark.integration
@pytest.mark.slow
def test_a_sweep_against_a_refusing_server_stops_before_any_job(refusing, tmp_path):
    """The launch exits non-zero in seconds with the refusal, and no job folder is created."""
    out, wall = _failed_setup(tmp_path, refusing(401, b"You are not authenticated."))
    assert "MLFLOW_TRACKING_USERNAME" in out and wall < 30, (wall, out)


@pytest.mark.integration
@pytest.mark.slow
def test_a_sweep_whose_parent_run_cannot_be_created_stops_before_any_job(tmp_path):
    """The experiment was deleted (MLflow refuses runs in it): no parent, so no sweep, and no cell."""
    from tests.helpers.stores import empty_store

    uri = empty_store(tmp_path / "mlflow.db")
    client = client_for(uri)
    client.delete_experiment(experiment_id(client, "it"))
    out, _ = _failed_setup(tmp_path, uri)
    assert "active" in out, out
    assert not client.search_runs([client.get_experiment_by_name("it").experiment_id], run_view_type=3)


@pytest.mark.integration
@pytest.mark.slow
def test_the_documented_shared_server_refuses_other_hosts_and_strangers(tmp_path, monkeypatch):
    """The server of docs/clusters.md, for real: allowed hosts named (here ``localhost``, the cluster's
    host name there) and basic authentication on. By another name (127.0.0.1) it answers ``/health``
    and refuses the API, and the check names ``--allowed-hosts``; by its name without credentials it
    refuses with 401, and the check names the variables; with them the sweep's first writes pass."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    auth = tmp_path / "basic_auth.ini"
    auth.write_text(
        "[mlflow]\ndefault_permission = READ\n"
        f"database_uri = sqlite:///{tmp_path}/auth.db\nadmin_username = admin\n"
        "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
    )
    env = {
        **os.environ,
        "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false",
        "MLFLOW_AUTH_CONFIG_PATH": str(auth),
        "MLFLOW_AUTH_ADMIN_PASSWORD": "a-long-admin-secret",
        "MLFLOW_FLASK_SERVER_SECRET_KEY": "a-flask-secret",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--app-name", "basic-auth",
         "--backend-store-uri", f"sqlite:///{tmp_path}/m.db", "--artifacts-destination", str(tmp_path / "a"),
         "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
         "--allowed-hosts", f"localhost,localhost:{port}"],
        env=env, start_new_session=True, stdout=open(tmp_path / "server.log", "w"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    for var in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD", "MLFLOW_TRACKING_TOKEN"):
        monkeypatch.delenv(var, raising=False)
    by_ip, by_name = f"http://127.0.0.1:{port}", f"http://localhost:{port}"
    try:
        deadline = time.time() + 120
        while True:
            try:
                check_reachable(by_ip, timeout_s=2)
                pytest.fail("a host the server does not allow was let through")
            except TrackingUnreachable as e:
                if "refuses" in str(e):
                    assert "HTTP 403" in str(e) and "--allowed-hosts naming '127.0.0.1'" in str(e), e
                    break
            assert proc.poll() is None and time.time() < deadline, (tmp_path / "server.log").read_text()
            time.sleep(0.5)
        with pytest.raises(TrackingUnreachable, match="HTTP 401.*MLFLOW_TRACKING_USERNAME"):
            check_reachable(by_name)
        monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", "admin")
        monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", "a-long-admin-secret")
        check_reachable(by_name, experiment="shared")
        client = client_for(by_name)
        run = client.create_run(experiment_id(client, "shared"))
        client.log_metric(run.info.run_id, "loss", 1.0)
        assert client.get_run(run.info.run_id).data.metrics == {"loss": 1.0}
    finally:
        os.killpg(proc.pid, 15)
        proc.wait(timeout=20)


def _serve(store, port, log):
    return subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", f"sqlite:///{store}/m.db",
         "--artifacts-destination", str(store / "artifacts"), "--host", "127.0.0.1", "--port", str(port),
         "--workers", "1"],
        env={**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"},
        start_new_session=True, stdout=open(log, "a"), stderr=subprocess.STDOUT,
    )  # fmt: skip


def _until_up(uri, proc, log, timeout_s=120):
    deadline = time.time() + timeout_s
    while True:
        try:
            check_reachable(uri, timeout_s=2)
            return
        except TrackingUnreachable:
            assert proc.poll() is None and time.time() < deadline, log.read_text()[-2000:]
            time.sleep(0.3)


@pytest.mark.integration
@pytest.mark.slow
def test_a_tracking_server_restart_mid_sweep_loses_nothing(toy_root, tmp_path):
    """The server is stopped while the first cell logs every step, for longer than a step, and
    started again on the same store: the sweep finishes, every cell FINISHED with every step's loss."""
    from mtlpose.data.format import read_split

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    store, log = tmp_path / "store", tmp_path / "server.log"
    store.mkdir()
    uri = f"http://127.0.0.1:{port}"
    server = _serve(store, port, log)
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    env.pop("MTLPOSE_SWEEP_ID", None)
    steps = 3 * (len(read_split(toy_root, "train")) // 4)  # 3 epochs of the whole train split, batch 4
    try:
        _until_up(uri, server, log)
        sweep = subprocess.Popen(
            [TRAIN, "-m", "sweep=quick", f"hydra.sweep.dir={tmp_path / 's'}", "tasks=h,ph", "weighting=ew",
             "tracking.experiment_name=it", f"data.root={toy_root}",
             *[o for o in TINY if "limit_train_batches" not in o and "max_epochs" not in o],
             "trainer.max_epochs=3", "++trainer.limit_train_batches=1.0"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        deadline = time.time() + 300
        while not list((tmp_path / "s").glob("*/epochs.csv")):  # the first cell is past its first epoch
            assert sweep.poll() is None and time.time() < deadline
            time.sleep(0.2)
        os.killpg(server.pid, 15)
        server.wait(timeout=30)
        time.sleep(8)  # the cell trains on, its writes waiting in MLflow's retries
        server = _serve(store, port, log)
        out, _ = sweep.communicate(timeout=600)
        assert sweep.returncode == 0 and "0 failed" in out, out[-3000:]
        client = client_for(uri)
        exp = experiment_id(client, "it")
        cells = [r for r in client.search_runs([exp]) if r.data.tags.get("kind") != "sweep"]
        assert len(cells) == 2
        for r in cells:
            assert r.info.status == "FINISHED", r.data.tags.get("error")
            assert r.data.metrics["train/steps"] == steps
            history = client.get_metric_history(r.info.run_id, "train/loss_H")
            assert sorted(m.step for m in history) == list(range(steps)), r.info.run_name
    finally:
        os.killpg(server.pid, 15)
        server.wait(timeout=30)
