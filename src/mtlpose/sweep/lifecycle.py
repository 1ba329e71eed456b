"""How a sweep's processes stop together: the launching process and the jobs it started.

The launching process (the Hydra multirun) hands its jobs its pid and start time in
``MTLPOSE_SWEEP_PID``. On SIGINT, SIGTERM or SIGHUP it stops every process it started
(:func:`stop_tree`: SIGTERM, which a job turns into its cell's KILLED record, then SIGKILL for what
is left) before it records the rest KILLED and exits. A job in another process watches the launching
process (:func:`watch_launcher`): when it is gone (killed without a chance to clean up) the job marks
its cell and the sweep's parent run KILLED and ends its process, so no worker trains on as an orphan.

Processes are read from ``/proc`` (Linux); elsewhere the tree is empty and the watch never fires.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from mtlpose import runs

log = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # of the launcher and of each job

_PROC = Path("/proc")


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, parent pid, start time) of a process from ``/proc/<pid>/stat``; None when it is gone."""
    try:
        text = (_PROC / str(pid) / "stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) ": the name may hold spaces
    return fields[0], int(fields[1]), int(fields[19])


def process_token(pid: int | None = None) -> str:
    """``<host>:<pid>:<start time>``: names a process even once its pid is reused."""
    pid = os.getpid() if pid is None else pid
    st = _stat(pid)
    return f"{socket.gethostname()}:{pid}:{st[2] if st else 0}"


def _parse(token: str) -> tuple[str, int, int] | None:
    try:
        host, pid, start = token.rsplit(":", 2)
        return host, int(pid), int(start)
    except ValueError:
        return None


def alive(token: str) -> bool:
    """Whether the process a :func:`process_token` names still runs (a zombie does not); a process
    of another host, or one this host cannot see, counts as alive."""
    parsed = _parse(token)
    if parsed is None or parsed[0] != socket.gethostname():
        return True
    _, pid, start = parsed
    st = _stat(pid)
    if st is None:
        return not _PROC.is_dir() and _pid_exists(pid)
    return st[0] not in ("Z", "X") and start in (0, st[2])


def _pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def descendants(pid: int) -> list[int]:
    """Every live process below ``pid`` (children, their children, ...), zombies left out."""
    children: dict[int, list[int]] = {}
    try:
        entries = [int(p.name) for p in _PROC.iterdir() if p.name.isdigit()]
    except OSError:
        return []
    for p in entries:
        st = _stat(p)
        if st is not None and st[0] not in ("Z", "X"):
            children.setdefault(st[1], []).append(p)
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _signal(pids: list[int], signum: int) -> None:
    for p in pids:
        try:
            os.kill(p, signum)
        except (ProcessLookupError, PermissionError):
            pass


def _resource_tracker(pid: int) -> bool:
    """A worker pool's resource tracker (loky's, multiprocessing's): left alone, it ends when its
    pool's process does, after unlinking what the pool registered. Killed, it leaks those, and the
    pool's exit starts another that prints a KeyError traceback for every name it never saw."""
    try:
        cmd = (_PROC / str(pid) / "cmdline").read_bytes()
    except OSError:
        return False
    return b"resource_tracker import main" in cmd


def stop_tree(pid: int | None = None, grace_s: float = 5.0) -> list[int]:
    """Stop every process below ``pid`` (default: this one): SIGTERM, and SIGKILL for those still
    running after ``grace_s``. Processes started meanwhile (a pool replacing a worker) are stopped
    too; resource trackers end by themselves with their pool. Returns the pids that needed SIGKILL."""
    pid = os.getpid() if pid is None else pid
    deadline = time.monotonic() + grace_s
    termed: set[int] = set()
    while True:
        left = [p for p in descendants(pid) if not _resource_tracker(p)]
        new = [p for p in left if p not in termed]
        _signal(new, signal.SIGTERM)
        termed.update(new)
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    _signal(left, signal.SIGKILL)
    return left


class _Watch:
    """The one watch of a job process: the launching process, the cell running now, what to do."""

    def __init__(self, token: str, interval_s: float) -> None:
        self.token, self.interval_s = token, interval_s
        self.running = False  # a cell is training in this process (its signal handlers are set)
        self.orphaned = False  # the launching process is gone
        self.on_orphan: Callable[[], None] | None = None  # records the sweep KILLED
        self.thread = threading.Thread(target=self._run, name="mtlpose-launcher-watch", daemon=True)

    def _run(self) -> None:
        while alive(self.token):
            time.sleep(self.interval_s)
        log.error("the sweep's launching process (%s) is gone: stopping this job", self.token)
        self.orphaned = True
        if self.running:
            # The cell's handler turns this into KeyboardInterrupt: the job records its run KILLED,
            # calls on_orphan and ends the process; this thread ends it if that does not happen.
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(20)
        elif self.on_orphan is not None:
            try:
                self.on_orphan()
            except Exception as e:  # noqa: BLE001 - the process ends either way
                log.error("while stopping an orphaned job: %s", e)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(1)


_watch: _Watch | None = None


def watch_launcher(interval_s: float = 1.0) -> _Watch | None:
    """Start (once per process) the watch of the launching process named by ``MTLPOSE_SWEEP_PID``;
    None in the launching process itself, or when no launcher is named."""
    global _watch
    token = os.environ.get(runs.LAUNCHER_ENV, "")
    parsed = _parse(token)
    # only a launcher on this host can be watched (a SLURM node's job sees the login node's pid)
    if parsed is None or parsed[0] != socket.gethostname() or parsed[1] == os.getpid():
        return None
    if _watch is None or _watch.token != token:
        _watch = _Watch(token, interval_s)
        _watch.thread.start()
    return _watch


def in_worker() -> bool:
    """Whether this process is a job started by a sweep's launching process (not the launcher)."""
    parsed = _parse(os.environ.get(runs.LAUNCHER_ENV, ""))
    return parsed is not None and (parsed[0], parsed[1]) != (socket.gethostname(), os.getpid())
