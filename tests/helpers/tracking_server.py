"""The shared tracking server of docs/clusters.md, for real: ``mlflow server --app-name basic-auth``
with its run store and its users on PostgreSQL (:mod:`tests.helpers.postgres`), artifacts on the
server's disk, host check and authentication on; a user that may write, whose credentials the
sweep's side passes as ``MLFLOW_TRACKING_USERNAME`` / ``MLFLOW_TRACKING_PASSWORD``."""

from __future__ import annotations

import base64
import json
import os
import secrets
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from tests.helpers.postgres import Postgres, free_port


@dataclass
class SharedServer:
    uri: str
    user: str
    password: str
    log: Path

    def env(self) -> dict[str, str]:
        """What the sweep's side exports (docs/clusters.md)."""
        return {
            "MLFLOW_TRACKING_URI": self.uri,
            "MLFLOW_TRACKING_USERNAME": self.user,
            "MLFLOW_TRACKING_PASSWORD": self.password,
        }


def _post(url: str, body: dict, user: str, password: str) -> None:
    auth = base64.b64encode(f"{user}:{password}".encode()).decode()
    request = urllib.request.Request(
        url,
        data=json.dumps(body).encode(),
        headers={"Authorization": f"Basic {auth}", "Content-Type": "application/json"},
        method="POST",
    )
    with urllib.request.urlopen(request, timeout=30):
        pass


def serve(folder: Path, pg: Postgres, timeout_s: float = 180.0):
    """Start the server on 127.0.0.1 (a free port) over ``pg``; returns (SharedServer, its process).

    The command is docs/clusters.md's with this machine's host, port and folders. Ready when the
    admin can create the writing user (the auth tables are migrated, the API answers)."""
    folder.mkdir(parents=True, exist_ok=True)
    # the database password in the server's environment (libpq's PGPASSWORD), not on its command line
    store, users = pg.create_database("mlflow", False), pg.create_database("mlflow_auth", False)
    admin_password = secrets.token_hex(16)
    ini = folder / "basic_auth.ini"
    ini.write_text(
        "[mlflow]\ndefault_permission = READ\n"
        f"database_uri = {users}\nadmin_username = admin\n"
        "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
        # a password's scrypt check costs ~0.1 s of the server's CPU, and a cell sends a request a
        # step: each worker checks a user's password once in 5 minutes (MLflow's default: always)
        "auth_cache_ttl_seconds = 300\n"
    )
    env = {
        **{k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")},
        "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false",  # no job runner: nothing here submits jobs
        "MLFLOW_AUTH_CONFIG_PATH": str(ini),
        "MLFLOW_AUTH_ADMIN_PASSWORD": admin_password,
        "MLFLOW_FLASK_SERVER_SECRET_KEY": secrets.token_hex(16),
        "PGPASSWORD": pg.password,
    }
    port = free_port()
    host = "127.0.0.1"  # the cluster's host name in the docs
    log = folder / "server.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--app-name", "basic-auth", "--host", host,
         "--port", str(port), "--allowed-hosts", f"{host},{host}:{port}",
         "--backend-store-uri", store, "--artifacts-destination", str(folder / "mlartifacts")],
        env=env, start_new_session=True, stdout=open(log, "w"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    uri = f"http://{host}:{port}"
    user, password = "sweeper", secrets.token_hex(16)
    deadline = time.time() + timeout_s
    while True:
        try:
            _post(f"{uri}/api/2.0/mlflow/users/create", {"username": user, "password": password},
                  "admin", admin_password)  # fmt: skip
            return SharedServer(uri, user, password, log), proc
        except (urllib.error.URLError, OSError) as e:
            if proc.poll() is not None or time.time() > deadline:
                stop(proc)
                raise RuntimeError(f"mlflow server did not start ({e}): {log.read_text()[-3000:]}") from None
            time.sleep(0.5)


def stop(proc: subprocess.Popen) -> None:
    """SIGTERM to the server's process group (its workers), SIGKILL after 20 s."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=20)
    except ProcessLookupError:
        pass
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
