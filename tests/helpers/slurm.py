"""A real single-node SLURM on loopback for the integration tests: munged, a private MariaDB,
slurmdbd (for ``sacct``, which submitit reads job states from), slurmctld and slurmd, each in the
foreground under this user, every state, spool, pid and log path in one private folder, every port
its own. :func:`start` waits until the node is ``idle``; :meth:`Cluster.stop` stops every daemon by
its pid, newest first."""

from __future__ import annotations

import getpass
import os
import shutil
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from tests.helpers.processes import free_ports

__all__ = ["PACKAGES", "Cluster", "missing", "start"]

# executable -> the Debian package that has it (tests/services/install.sh installs them)
PACKAGES = {
    "munged": "munge",
    "mariadbd": "mariadb-server",
    "mariadb-install-db": "mariadb-server",
    "slurmdbd": "slurmdbd",
    "slurmctld": "slurmctld",
    "slurmd": "slurmd",
    "sbatch": "slurm-client",
    "sacctmgr": "slurm-client",
}

CLUSTER = "mtlposetest"
PARTITION = "test"


def missing() -> list[str]:
    """The executables of :data:`PACKAGES` not found, with their package (``slurmd (slurmd)``)."""
    found = lambda exe: shutil.which(exe) or shutil.which(exe, path="/usr/sbin:/sbin")  # noqa: E731
    return [f"{exe} ({pkg})" for exe, pkg in PACKAGES.items() if not found(exe)]


def _exe(name: str) -> str:
    return shutil.which(name) or shutil.which(name, path="/usr/sbin:/sbin") or name


def _gone(proc: subprocess.Popen) -> bool:
    """Ended (reaped), or a zombie: exited daemons can stay zombies for seconds under some inits."""
    if proc.poll() is not None:
        return True
    try:
        return (Path("/proc") / str(proc.pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] in "ZX"
    except OSError:
        return True


@dataclass
class Cluster:
    """The running daemons and where their files are. ``env``: what a SLURM command needs."""

    root: Path
    conf: Path
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    @property
    def env(self) -> dict[str, str]:
        return {**os.environ, "SLURM_CONF": str(self.conf)}

    def run(self, *cmd: str, check: bool = True, timeout: float = 30) -> str:
        """A SLURM command against this cluster; its stdout."""
        out = subprocess.run(
            [_exe(cmd[0]), *cmd[1:]], env=self.env, capture_output=True, text=True, timeout=timeout
        )
        if check and out.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} exited {out.returncode}: {out.stderr.strip()}")
        return out.stdout

    def logs(self, chars: int = 1500) -> str:
        return "\n".join(
            f"== {p.name}\n{p.read_text(errors='replace')[-chars:]}" for p in sorted(self.root.glob("log/*"))
        )

    def _spawn(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(self.root / "log" / f"{name}.out", "w")
        proc = subprocess.Popen(
            cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip
        log.close()
        self.procs[name] = proc
        return proc

    def _wait(self, what: str, cond, timeout_s: float = 60) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if cond():
                    return
            except (OSError, RuntimeError, subprocess.SubprocessError):
                pass
            dead = [n for n, p in self.procs.items() if p.poll() is not None]
            if dead or time.monotonic() > deadline:
                why = f"{', '.join(dead)} exited" if dead else f"not within {timeout_s:.0f} s"
                raise RuntimeError(f"the test cluster did not start ({what}: {why})\n{self.logs()}")
            time.sleep(0.2)

    def stop(self) -> None:
        """SIGTERM to every daemon, newest first, each waited for (gone or a zombie); SIGKILL after 20 s."""
        for name in reversed(list(self.procs)):
            proc = self.procs.pop(name)
            if _gone(proc):
                proc.poll()
                continue
            proc.terminate()
            deadline = time.monotonic() + 20
            while not _gone(proc) and time.monotonic() < deadline:
                time.sleep(0.05)
            if not _gone(proc):
                proc.kill()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass


def _write(path: Path, text: str, mode: int = 0o644) -> None:
    path.write_text(text)
    path.chmod(mode)


def start(root: Path, cpus: int | None = None, memory_mb: int = 8192) -> Cluster:
    """Start the cluster in the empty folder ``root``; raises RuntimeError with the daemons' logs when
    a daemon exits or the node is not ``idle`` within a minute (the caller stops what did start)."""
    user = getpass.getuser()
    cpus = cpus or os.cpu_count() or 1
    root.mkdir(parents=True, exist_ok=True)
    for d in ("log", "state", "spool", "run", "db", "munge-key", "munge"):
        (root / d).mkdir(exist_ok=True)
    (root / "munge-key").chmod(0o700)
    (root / "munge").chmod(0o755)  # munged's socket folder: readable by every client
    sock, key = root / "munge" / "munge.sock", root / "munge-key" / "munge.key"
    _write(key, os.urandom(1024).hex()[:1024], 0o400)
    db_port, dbd_port, ctld_port, slurmd_port = free_ports(4)
    host = socket.gethostname().split(".")[0]
    slurm_conf = root / "slurm.conf"
    cluster = Cluster(root, slurm_conf)
    db_pass = os.urandom(8).hex()
    _write(
        root / "slurmdbd.conf",
        f"""AuthType=auth/munge
AuthInfo=socket={sock}
DbdHost={host}
DbdAddr=127.0.0.1
DbdPort={dbd_port}
SlurmUser={user}
LogFile={root}/log/slurmdbd.log
PidFile={root}/run/slurmdbd.pid
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort={db_port}
StorageUser=slurm
StoragePass={db_pass}
StorageLoc=slurm_acct_db
""",
        0o600,
    )
    _write(
        slurm_conf,
        f"""ClusterName={CLUSTER}
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={slurmd_port}
SlurmUser={user}
SlurmdUser={user}
AuthType=auth/munge
AuthInfo=socket={sock},cred_expire=5
StateSaveLocation={root}/state
SlurmdSpoolDir={root}/spool
SlurmctldPidFile={root}/run/slurmctld.pid
SlurmdPidFile={root}/run/slurmd.pid
SlurmctldLogFile={root}/log/slurmctld.log
SlurmdLogFile={root}/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=127.0.0.1
AccountingStoragePort={dbd_port}
AccountingStoragePass={sock}
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerParameters=bf_interval=1,sched_interval=2
MinJobAge=600
KillWait=10
ReturnToService=2
MailProg=/bin/true
MpiDefault=none
NodeName=localhost NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={memory_mb} State=UNKNOWN
PartitionName={PARTITION} Nodes=localhost Default=YES MaxTime=INFINITE State=UP
""",
    )
    try:
        cluster._spawn(
            "munged",
            [_exe("munged"), "-F", "--force", f"--socket={sock}", f"--key-file={key}",
             f"--pid-file={root}/run/munged.pid", f"--log-file={root}/log/munged.log",
             f"--seed-file={root}/munge-key/munged.seed"],
        )  # fmt: skip
        cluster._wait("munged's socket", sock.exists)
        datadir = root / "db" / "data"
        subprocess.run(
            [_exe("mariadb-install-db"), "--no-defaults", f"--datadir={datadir}", f"--user={user}",
             "--skip-test-db", "--auth-root-authentication-method=socket"],
            check=True, capture_output=True, timeout=120,
        )  # fmt: skip
        db_sock = root / "db" / "mysqld.sock"
        cluster._spawn(
            "mariadbd",
            [_exe("mariadbd"), "--no-defaults", f"--datadir={datadir}", f"--port={db_port}",
             "--bind-address=127.0.0.1", f"--socket={db_sock}", f"--pid-file={root}/run/mariadbd.pid",
             f"--user={user}", f"--log-error={root}/log/mariadbd.log", "--skip-log-bin",
             "--innodb-buffer-pool-size=16M", "--innodb-log-file-size=8M"],
        )  # fmt: skip
        sql = (
            f"CREATE USER 'slurm'@'127.0.0.1' IDENTIFIED BY '{db_pass}'; "
            "GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1'; FLUSH PRIVILEGES;"
        )
        mariadb = [_exe("mariadb"), "--no-defaults", f"--socket={db_sock}", "-u", user]
        cluster._wait(
            "MariaDB",
            lambda: subprocess.run([*mariadb, "-e", "SELECT 1"], capture_output=True).returncode == 0,
        )
        subprocess.run([*mariadb, "-e", sql], check=True, capture_output=True, timeout=30)
        cluster._spawn("slurmdbd", [_exe("slurmdbd"), "-D"])  # reads slurmdbd.conf beside SLURM_CONF
        cluster._wait(
            "slurmdbd", lambda: cluster.run("sacctmgr", "-n", "list", "cluster", timeout=10) is not None
        )
        cluster.run("sacctmgr", "-i", "add", "cluster", CLUSTER)
        cluster._spawn("slurmctld", [_exe("slurmctld"), "-D", "-f", str(slurm_conf)])
        cluster._wait("slurmctld", lambda: cluster.run("scontrol", "ping", timeout=10) and True)
        cluster._spawn("slurmd", [_exe("slurmd"), "-D", "-N", "localhost", "-f", str(slurm_conf)])
        cluster._wait(
            "the node idle", lambda: cluster.run("sinfo", "-h", "-o", "%t", timeout=10).strip() == "idle"
        )
    except BaseException:
        cluster.stop()
        raise
    return cluster
