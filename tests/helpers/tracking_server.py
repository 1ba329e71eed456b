"""The shared tracking server of docs/clusters.md, for real, started by the docs' own commands
(:func:`serve`): ``mlflow server --app-name basic-auth`` with its run store and its users on
PostgreSQL (:mod:`tests.helpers.postgres`), artifacts on the server's disk, host check and
authentication on; a user that may write, whose credentials the sweep's side passes as
``MLFLOW_TRACKING_USERNAME`` / ``MLFLOW_TRACKING_PASSWORD``."""

from __future__ import annotations

import os
import signal
import subprocess
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from tests.helpers import docs
from tests.helpers.postgres import Postgres
from tests.helpers.processes import free_ports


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


def serve(folder: Path, pg: Postgres, timeout_s: float = 180.0):
    """Run docs/clusters.md's "A shared tracking server" commands as written, on this machine: the
    databases on ``pg``, the users' ini, the server in the background (on 127.0.0.1 and a free port)
    and the sweep's user; returns (SharedServer, the server's process).

    The session starts without any ``MLFLOW_`` variable of this process; ``PG*`` say where the
    database is and its role's password (what the docs' reader has on the database's host)."""
    folder.mkdir(parents=True, exist_ok=True)
    (port,) = free_ports(1)
    shrink = docs.Shrink(
        text={
            "--host 0.0.0.0 --port 5000": f"--host 127.0.0.1 --port {port}",
            "mlflow-host:5000": f"127.0.0.1:{port}",
            "mlflow-host": "127.0.0.1",
            "db-host:5432": f"127.0.0.1:{pg.port}",
        }
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_", "PG"))}
    env.update(SHARED=str(folder), PGHOST="127.0.0.1", PGPORT=str(pg.port), PGUSER=pg.role,
               PGPASSWORD=pg.password)  # fmt: skip
    session = docs.Session(env, folder)
    log = folder / "server.log"
    proc = None
    try:
        for command in map(shrink, docs.commands("A shared tracking server")):
            if docs.kind(command) == "mlflow":
                proc = session.start(command, log)
                _wait_until_up(f"http://127.0.0.1:{port}", proc, log, timeout_s)
            else:
                session.run(command)
    except BaseException:
        if proc is not None:
            stop(proc)
        raise
    assert proc is not None, "docs/clusters.md starts no mlflow server"
    e = session.env
    user, password = e["MLFLOW_TRACKING_USERNAME"], e["MLFLOW_TRACKING_PASSWORD"]
    return SharedServer(e["MLFLOW_TRACKING_URI"], user, password, log), proc


def _wait_until_up(uri: str, proc: subprocess.Popen, log: Path, timeout_s: float) -> None:
    """Until the server's API answers (its auth tables migrated): a 401 to a request without
    credentials is an answer."""
    deadline = time.time() + timeout_s
    while True:
        try:
            urllib.request.urlopen(f"{uri}/api/2.0/mlflow/experiments/search?max_results=1", timeout=5)
            return
        except urllib.error.HTTPError:
            return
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
