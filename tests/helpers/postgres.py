"""A real PostgreSQL server for tests: Debian's ``postgresql`` in a private data folder, on
127.0.0.1 and a free port, run by an ordinary user (PostgreSQL refuses to run as root), stopped
after. ``tests/services/install.sh`` installs the package; without it the tests that need it skip.
"""

from __future__ import annotations

import glob
import os
import pwd
import secrets
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from tests.helpers.processes import free_ports

# The ordinary user the server runs as when the tests run as root (created when missing).
USER = "mtlpose-pg"


def binaries() -> Path | None:
    """The folder of the newest installed PostgreSQL's ``initdb`` and ``postgres``, or None."""
    found = sorted(
        (Path(p).parent for p in glob.glob("/usr/lib/postgresql/*/bin/initdb")),
        key=lambda p: int(p.parent.name) if p.parent.name.isdigit() else 0,
    )
    if found:
        return found[-1]
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb and shutil.which("postgres") else None


def missing() -> str | None:
    """Why no server can be started here (the skip reason), or None."""
    if binaries() is None:
        return "PostgreSQL is not installed (tests/services/install.sh installs Debian's postgresql)"
    try:
        import psycopg2  # noqa: F401 - MLflow's driver
    except ImportError:
        return "psycopg2 is not installed (pip install -e '.[dev]')"
    return None


def _ordinary_user() -> pwd.struct_passwd | None:
    """The account the server runs as: None (this one) unless this process is root; then ``USER``,
    created when missing (two test processes may create it at once: the loser finds it)."""
    if os.geteuid() != 0:
        return None
    try:
        return pwd.getpwnam(USER)
    except KeyError:
        pass
    made = subprocess.run(
        ["useradd", "--system", "--no-create-home", "--shell", "/usr/sbin/nologin", USER],
        capture_output=True,
        text=True,
    )
    try:
        return pwd.getpwnam(USER)
    except KeyError:
        raise RuntimeError(f"could not create the user {USER}: {made.stderr.strip()}") from None


class Postgres:
    """``with Postgres() as pg:`` a running server; ``pg.create_database(db)`` creates database
    ``db`` and returns its SQLAlchemy URI, as the server's superuser ``mlflow`` with a password."""

    def __init__(self) -> None:
        self.bin = binaries()
        if self.bin is None:
            raise RuntimeError(missing())
        self.user = _ordinary_user()
        self.role, self.password = "mlflow", secrets.token_hex(16)
        (self.port,) = free_ports(1)
        # Below /tmp, not pytest's tmp_path: root's pytest folders are closed to the server's user.
        self.folder = Path(tempfile.mkdtemp(prefix="mtlpose-pg-"))
        self.data = self.folder / "data"
        self.log = self.folder / "postgres.log"
        self.proc: subprocess.Popen | None = None

    def _run_as(self) -> dict:
        """Popen's arguments that run a command as the server's user, in its folder."""
        kw = {"cwd": self.folder, "env": {"PATH": os.environ.get("PATH", ""), "LC_ALL": "C.UTF-8"}}
        if self.user is not None:
            kw.update(user=self.user.pw_uid, group=self.user.pw_gid, extra_groups=[])
            kw["env"]["HOME"] = str(self.folder)
        return kw

    def start(self, timeout_s: float = 60.0) -> Postgres:
        pwfile = self.folder / "pw"
        pwfile.write_text(self.password + "\n")
        if self.user is not None:
            for p in (self.folder, pwfile):
                os.chown(p, self.user.pw_uid, self.user.pw_gid)
        os.chmod(self.folder, 0o700)
        init = subprocess.run(
            [str(self.bin / "initdb"), "-D", str(self.data), "-U", self.role, f"--pwfile={pwfile}",
             "--auth-host=scram-sha-256", "--auth-local=trust", "-E", "UTF8", "--no-sync"],
            capture_output=True, text=True, timeout=120, **self._run_as(),
        )  # fmt: skip
        pwfile.unlink()
        if init.returncode != 0:
            raise RuntimeError(f"initdb failed: {init.stdout[-2000:]}{init.stderr[-2000:]}")
        self.proc = subprocess.Popen(
            [str(self.bin / "postgres"), "-D", str(self.data), "-c", "listen_addresses=127.0.0.1",
             "-p", str(self.port), "-k", str(self.folder), "-c", "fsync=off", "-c", "max_connections=200"],
            stdout=open(self.log, "w"), stderr=subprocess.STDOUT, start_new_session=True, **self._run_as(),
        )  # fmt: skip
        deadline = time.time() + timeout_s
        while True:
            try:
                self._connect("postgres").close()
                return self
            except Exception:  # noqa: BLE001 - not accepting connections yet
                if self.proc.poll() is not None or time.time() > deadline:
                    self.stop()
                    raise RuntimeError(f"postgres did not start: {self.log.read_text()[-2000:]}") from None
                time.sleep(0.2)

    def _connect(self, db: str):
        import psycopg2

        return psycopg2.connect(
            host="127.0.0.1",
            port=self.port,
            user=self.role,
            password=self.password,
            dbname=db,
            connect_timeout=5,
        )

    def create_database(self, name: str, with_password: bool = True) -> str:
        con = self._connect("postgres")
        try:
            con.autocommit = True
            with con.cursor() as cur:
                cur.execute(f'CREATE DATABASE "{name}"')
        finally:
            con.close()
        return self.uri(name, with_password)

    def uri(self, db: str, with_password: bool = True) -> str:
        """The driver named: SQLAlchemy 2.1 reads a bare ``postgresql://`` as psycopg 3, 2.0 as
        psycopg2. Without the password, libpq takes it from ``PGPASSWORD`` (or ``~/.pgpass``)."""
        secret = f":{self.password}" if with_password else ""
        return f"postgresql+psycopg2://{self.role}{secret}@127.0.0.1:{self.port}/{db}"

    def stop(self) -> None:
        """Fast shutdown (SIGINT: sessions ended, no checkpoint wait); SIGKILL to what is left."""
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGINT)  # the postmaster ends its backends itself
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)
        shutil.rmtree(self.folder, ignore_errors=True)

    def __enter__(self) -> Postgres:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
