import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tests.helpers import slurm
from tests.helpers.processes import free_ports

RAY = str(Path(sys.executable).parent / "ray")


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


@pytest.fixture(scope="session")
def cluster(tmp_path_factory):
    """A real SLURM with accounting, SLURM_CONF exported while the module runs; every daemon stopped
    by its pid after. Skipped, naming the packages, where they are not installed."""
    lacking = slurm.missing()
    if lacking:
        pytest.skip(f"a real SLURM needs {', '.join(lacking)} (tests/services/install.sh installs them)")
    c = slurm.start(tmp_path_factory.mktemp("slurm"))
    old = os.environ.get("SLURM_CONF")
    os.environ["SLURM_CONF"] = str(c.conf)
    try:
        yield c
    finally:
        c.stop()
        if old is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = old


@pytest.fixture(scope="session")
def ray_head():
    """``ray start --head`` on free ports with its own temp dir and token; its process group is stopped
    after. Yields (address, token). The temp dir is short: Ray's unix sockets live below it (~107 chars)."""
    gcs, client, agent, dashboard = free_ports(4)
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp" if os.path.isdir("/tmp") else None)
    token = secrets.token_hex(32)
    # Nothing of the sweep's environment: Ray workers must get the tracking store from the launcher.
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_", "MTLPOSE_", "RAY_"))}
    env["RAY_AUTH_TOKEN"] = token
    cmd = [
        RAY, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={gcs}",
        f"--ray-client-server-port={client}", f"--dashboard-agent-listen-port={agent}",
        f"--dashboard-port={dashboard}", "--include-dashboard=false", "--num-cpus=2",
        "--object-store-memory=78643200", f"--temp-dir={temp}", "--disable-usage-stats",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        out, _ = proc.communicate(timeout=120)  # `ray start` returns once the node runs
        assert proc.returncode == 0, out[-3000:]
        yield f"127.0.0.1:{gcs}", token
    finally:
        _stop_group(proc.pid)
        shutil.rmtree(temp, ignore_errors=True)


def _stop_group(pgid: int, grace_s: float = 3.0) -> None:
    """SIGTERM to the node's processes (they share `ray start`'s session), SIGKILL to what is left."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            return
        deadline = time.time() + grace_s
        while time.time() < deadline:
            try:
                os.killpg(pgid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.2)
