"""What a sweep prints: a header, one line per cell as it finishes, a bar with the ETA, a summary.

The launching process reads how each job ended from ``<sweep dir>/.cells/<job>.json`` (written by
:func:`mtlpose.sweep.job.run_cell`), so it works the same for every launcher: the jobs may run in
this process, in joblib workers or on SLURM nodes that share the sweep folder.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path

from tqdm import tqdm

from mtlpose import runs

__all__ = [
    "CELLS_DIR",
    "Progress",
    "count_jobs",
    "duration",
    "failed_cells",
    "grid_jobs",
    "status_file",
    "summary",
]

CELLS_DIR = ".cells"  # <sweep dir>/.cells/<parent run>/<job number>.json: how each job of a launch ended

# how a job ended (its status file) -> the word of the summary
OUTCOMES = {
    "FINISHED": "trained",
    "REUSED": "reused",
    "SKIPPED": "skipped",
    "FAILED": "failed",
    "KILLED": "killed",
}


def status_folder(sweep_dir: str | Path, launch: str | None) -> Path:
    """Where the jobs of one launch (its parent run id) write how they ended: a relaunch into the same
    sweep folder has its own, so an earlier launch's jobs are never shown as this one's."""
    folder = Path(sweep_dir) / CELLS_DIR
    return folder / launch if launch else folder


def status_file(sweep_dir: str | Path, launch: str | None, job: int | str) -> Path:
    return status_folder(sweep_dir, launch) / f"{job}.json"


def duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    m, s = divmod(seconds, 60)
    return f"{m} min {s:02d} s" if m < 60 else f"{m // 60} h {m % 60:02d} min"


def grid_jobs(sweeper: Mapping | None, cli_overrides: list[str]) -> list[list[str]]:
    """The jobs the grid's sweeper makes of its params, ``also`` products, ``extra`` cells and the
    command line (each a list of overrides)."""
    from hydra_plugins.mtlpose_grid_sweeper.grid_sweeper import expand

    sweeper = sweeper or {}
    return expand(sweeper.get("params"), cli_overrides, sweeper.get("extra"), sweeper.get("also"))


def count_jobs(sweeper: Mapping | None, cli_overrides: list[str]) -> int:
    """The number of jobs of :func:`grid_jobs` (1: a plain multirun of one job)."""
    return len(grid_jobs(sweeper, cli_overrides)) or 1


def _line(done: int, total: int, cell: dict, eta: str) -> str:
    name = cell.get("name", f"job {cell.get('job')}")
    status = cell.get("status")
    head = f"[{done:>{len(str(total))}}/{total}] {name:<22}"
    if status == "FINISHED":
        scores = "  ".join(
            f"{h} {m:.3f} [{lo:.3f}, {hi:.3f}]" for h, (m, lo, hi) in sorted(cell.get("heads", {}).items())
        )
        body = f"{duration(cell.get('wall_s', 0)):>8}  {scores}"
    elif status in ("FAILED", "KILLED"):
        body = f"{status:>8}  after {duration(cell.get('wall_s', 0))}: {cell.get('note', '')}"
    else:  # REUSED / SKIPPED
        body = f"{str(status).lower():>8}  {cell.get('note', '')}"
    if cell.get(runs.RESUMED_FROM_EPOCH) is not None:
        body += f"  (resumed from epoch {cell[runs.RESUMED_FROM_EPOCH]})"
    if cell.get("retrained"):
        body += f"  (trained again: {cell['retrained']})"
    return f"{head} {body}" + (f"  — ETA {eta}" if eta else "")


_failed = {"cells": 0}  # the FAILED cells of this process's last launch (its summary's count)


def failed_cells(n: int | None = None) -> int:
    """The FAILED cells of the last launch this process ran: set by the launch's summary (``n``),
    read by the command, which exits non-zero on any (a Hydra callback cannot: Hydra turns its
    exceptions into warnings)."""
    if n is not None:
        _failed["cells"] = n
    return _failed["cells"]


def summary(counts: dict[str, int]) -> tuple[int, int, str]:
    """(cells, failed, what each job did) of a launch's jobs per status, as :meth:`Progress.stop`
    counts them: cells are the jobs with a run of their own (all but the skipped), failed the FAILED
    and KILLED ones."""
    cells = sum(n for s, n in counts.items() if s != "SKIPPED")
    failed = counts.get("FAILED", 0) + counts.get("KILLED", 0)
    words = [f"{counts.get(s, 0)} {w}" for s, w in OUTCOMES.items() if counts.get(s) or s == "FINISHED"]
    words += [f"{n} {s.lower()}" for s, n in sorted(counts.items()) if s not in OUTCOMES]
    return cells, failed, ", ".join(words)


class Progress:
    """Polls the sweep folder for finished jobs and prints them (a daemon thread)."""

    def __init__(
        self,
        sweep_dir: str | Path,
        total: int,
        parallel: int = 1,
        interval_s: float = 2.0,
        out=None,
        launch: str | None = None,
    ) -> None:
        self.folder = status_folder(sweep_dir, launch)
        self.total, self.parallel, self.interval_s = total, max(1, parallel), interval_s
        self.out = out or sys.stdout
        self.seen: dict[str, dict] = {}
        self.t0 = time.time()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # a bar on a terminal only (disable=None); a log file gets the lines alone
        self.bar = tqdm(
            total=total, unit="job", leave=False, file=sys.stderr, dynamic_ncols=True, disable=None
        )

    def start(self) -> Progress:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.poll()

    def poll(self) -> None:
        files = (
            sorted(self.folder.glob("*.json"), key=lambda p: p.stat().st_mtime)
            if self.folder.is_dir()
            else []
        )
        for f in files:
            if f.name in self.seen:
                continue
            try:
                cell = json.loads(f.read_text())
            except (OSError, json.JSONDecodeError):
                continue  # being written: the next poll reads it
            self.add(cell, f.name)

    def add(self, cell: dict, key: str | None = None) -> None:
        """Print the line of a job that ended (one the launching process recorded: ``key`` None)."""
        self.seen[key or f"~{len(self.seen)}"] = cell
        self.bar.write(_line(len(self.seen), self.total, cell, self.eta()), file=self.out)
        self.bar.update(1)

    def counts(self) -> dict[str, int]:
        """The jobs per status of the lines printed."""
        counts: dict[str, int] = {}
        for cell in self.seen.values():
            counts[cell.get("status", "?")] = counts.get(cell.get("status", "?"), 0) + 1
        return counts

    def eta(self) -> str:
        """Jobs left x the mean wall time of the cells that trained / cells at a time (skipped and
        reused jobs take no time, but the single-task duplicates come first in a grid)."""
        left = self.total - len(self.seen)
        trained = [c["wall_s"] for c in self.seen.values() if c.get("status") in ("FINISHED", "FAILED")]
        if left <= 0 or not trained:
            return ""
        return duration(left * sum(trained) / len(trained) / self.parallel)

    def stop(self) -> dict[str, int]:
        """Last poll; returns the count of jobs per status."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.poll()
        self.bar.close()
        return self.counts()
