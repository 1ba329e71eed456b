"""A tracking server that refuses the sweep fails it before any training, naming what to set."""

import http.server
import os
import socket
import subprocess
import sys
import threading
import time

import pytest

from mtlpose.sweep import tracking
from tests.sweep.test_sweep import TINY, TRAIN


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
    with pytest.raises(tracking.TrackingUnreachable, match="HTTP 401.*MLFLOW_TRACKING_USERNAME"):
        tracking.check_reachable(credentials)
    hosts = refusing(403, b"Invalid Host header - possible DNS rebinding attack detected")
    with pytest.raises(tracking.TrackingUnreachable, match="HTTP 403.*--allowed-hosts naming '127.0.0.1'"):
        tracking.check_reachable(hosts)


@pytest.mark.integration
@pytest.mark.slow
def test_a_sweep_against_a_refusing_server_stops_before_any_job(refusing, tmp_path):
    """The launch exits non-zero in seconds with the refusal, and no job folder is created."""
    uri = refusing(401, b"You are not authenticated.")
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    env.pop("MTLPOSE_SWEEP_ID", None)
    t0 = time.time()
    out = subprocess.run(
        [TRAIN, "-m", "sweep=quick", f"hydra.sweep.dir={tmp_path / 's'}", "tasks=h,ph", "weighting=ew",
         f"data.root={tmp_path}", *TINY],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    wall = time.time() - t0
    assert out.returncode != 0
    err = out.stderr
    assert "the sweep cannot start (no job was launched)" in err and "MLFLOW_TRACKING_USERNAME" in err, err
    assert wall < 30, wall
    assert not list((tmp_path / "s").glob("*/train.log"))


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
                tracking.check_reachable(by_ip, timeout_s=2)
                pytest.fail("a host the server does not allow was let through")
            except tracking.TrackingUnreachable as e:
                if "refuses" in str(e):
                    assert "HTTP 403" in str(e) and "--allowed-hosts naming '127.0.0.1'" in str(e), e
                    break
            assert proc.poll() is None and time.time() < deadline, (tmp_path / "server.log").read_text()
            time.sleep(0.5)
        with pytest.raises(tracking.TrackingUnreachable, match="HTTP 401.*MLFLOW_TRACKING_USERNAME"):
            tracking.check_reachable(by_name)
        monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", "admin")
        monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", "a-long-admin-secret")
        tracking.check_reachable(by_name, experiment="shared")
        client = tracking.client_for(by_name)
        run = client.create_run(tracking.experiment_id(client, "shared"))
        client.log_metric(run.info.run_id, "loss", 1.0)
        assert client.get_run(run.info.run_id).data.metrics == {"loss": 1.0}
    finally:
        os.killpg(proc.pid, 15)
        proc.wait(timeout=20)
