"""docs/clusters.md as commands: its ``bash`` blocks split into shell commands, the substitutions
that shrink them to this machine (named here, one table each), and a shell session that runs them
in order with one environment, as a user pasting them into a terminal would.

What is substituted, and why (everything else runs as written):

* host names and ports: ``mlflow-host:5000`` and ``--host 0.0.0.0 --port 5000`` (the server, on
  loopback and a free port), ``db-host:5432`` (the test's PostgreSQL), ``HEAD_HOST:6379`` (the test's
  Ray head); the partitions ``cpu`` and ``gpu`` (the test cluster has one);
* GPUs by CPUs: ``gpus_per_node`` and ``num_gpus`` 0, four GPUs a cell by two gloo ranks
  (``tasks_per_node``, ``trainer.devices``), four parallel jobs by two; memory and CPUs a job to the
  test cluster's slots;
* sizes, as the shrunk paper test (:data:`tests.helpers.sweeps.PAPER_SHRUNK`): a tiny backbone, 64 px,
  a few steps, one cell of the grid (``tasks=ph weighting=ew``), 24 rendered images, two shards;
* ``pretrained=True`` and the ImageNet architecture of the staging line (no model hub here: the
  tiny backbone's random weights are staged the same way, to the same file);
* where each launch writes: its own sweep folder and experiment (the lines would otherwise reuse
  each other's cell).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mtlpose.paths import ROOT

CLUSTERS = ROOT / "docs" / "clusters.md"

# what the commands start with, and who runs them: a command of the docs that is none of these is
# one the test does not know (tests/sweep/test_docs_clusters.py fails the quick tier on it)
KINDS = {
    "export": "an environment variable of the session",
    "mkdir": "a folder",
    "cat": "a file from a here-document",
    "mtlpose-render": "the renderer on SLURM",
    "python": "the staged weights",
    "createdb": "a PostgreSQL database",
    "mlflow": "the tracking server (in the background, until the test ends)",
    "curl": "a request to the tracking server",
    "mtlpose-train": "a launch of the grid",
    "sbatch": "the launcher as a SLURM job",
}


def section(heading: str, doc: Path = CLUSTERS) -> str:
    """The text of the doc under the heading ``heading``, up to the next heading (a ``#`` line inside
    a code block is a shell comment, not a heading)."""
    out: list[str] = []
    inside = fenced = False
    for line in doc.read_text().splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and re.match(r"#+ ", line):
            if inside:
                break
            inside = line.split(None, 1)[1] == heading
            continue
        if inside:
            out.append(line)
    assert out, f"{doc.name} has no section '{heading}'"
    return "\n".join(out) + "\n"


def commands(heading: str | None = None, doc: Path = CLUSTERS) -> list[str]:
    """Every shell command of the doc's ``bash`` blocks (of one section), in order: comment lines
    dropped, lines ending in ``\\`` joined to the next, a here-document kept whole with its command."""
    out: list[str] = []
    text = section(heading, doc) if heading else doc.read_text()
    for block in re.findall(r"^```bash\n(.*?)^```", text, flags=re.S | re.M):
        lines = block.splitlines()
        i = 0
        while i < len(lines):
            line = lines[i]
            i += 1
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            while line.endswith("\\") and i < len(lines):
                line = line[:-1].rstrip() + " " + lines[i].strip()
                i += 1
            heredoc = re.search(r"<<-?\s*'?(\w+)'?", line)
            if heredoc:
                end = heredoc.group(1)
                body = []
                while i < len(lines) and lines[i] != end:
                    body.append(lines[i])
                    i += 1
                i += 1
                line = "\n".join([line, *body, end])
            out.append(line)
    return out


def kind(command: str) -> str | None:
    """The first word of a command if :data:`KINDS` knows it, else None."""
    word = command.split(None, 1)[0]
    return word if word in KINDS else None


@dataclass
class Shrink:
    """Text replaced in a command (``text``: old -> new, in order), ``key=value`` overrides replaced
    where a command sets the key (``values``: key -> new value), and overrides added at the end of a
    program's arguments where it does not (``added``: program -> overrides)."""

    text: Mapping[str, str] = field(default_factory=dict)
    values: Mapping[str, str] = field(default_factory=dict)
    added: Mapping[str, Sequence[str]] = field(default_factory=dict)

    def __call__(self, command: str) -> str:
        for old, new in self.text.items():
            command = command.replace(old, new)
        for key, value in self.values.items():
            command = re.sub(rf"(?<![\w.+~/-]){re.escape(key)}=[^\s\"']+", f"{key}={value}", command)
        for program, overrides in self.added.items():
            extra = " ".join(o for o in overrides if not _sets(command, o.split("=")[0]))
            if command.split(None, 1)[0] == program:
                command = f"{command} {extra}"
            elif program in command:  # a command inside a quoted argument (sbatch --wrap "..."): its end
                start = command.index(program)
                end = command.index('"', start)
                command = f"{command[:end]} {extra}{command[end:]}"
        return command


def _sets(command: str, key: str) -> bool:
    return re.search(rf"(?<![\w.]){re.escape(key)}=", command) is not None


class Session:
    """A shell session: each command runs in ``bash`` with the session's environment, and an
    ``export`` changes it for the commands after. Long-running commands (the tracking server) are
    started in the background through :meth:`start`."""

    def __init__(self, env: Mapping[str, str], cwd: Path) -> None:
        venv = str(Path(sys.executable).parent)  # `python`, `mlflow`, `mtlpose-*` of this install
        self.env = {**env, "PATH": f"{venv}:{env.get('PATH', os.environ.get('PATH', ''))}"}
        self.cwd = cwd
        self.background: list[subprocess.Popen] = []

    def run(self, command: str, timeout_s: float = 900) -> subprocess.CompletedProcess:
        """Run one command; an ``export`` updates the environment. Raises with its output on failure."""
        if command.startswith("export "):
            script = f"{command}\nenv -0"
        else:
            script = command
        out = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", script],
            env=self.env, cwd=self.cwd, capture_output=True, text=True, timeout=timeout_s,
        )  # fmt: skip
        if out.returncode != 0:
            raise AssertionError(
                f"`{command}` exited {out.returncode}:\n{out.stdout[-4000:]}\n{out.stderr[-4000:]}"
            )
        if command.startswith("export "):
            self.env = dict(item.split("=", 1) for item in out.stdout.split("\0") if "=" in item)
            out = subprocess.CompletedProcess(out.args, 0, "", out.stderr)
        return out

    def start(self, command: str, log: Path) -> subprocess.Popen:
        """Start a command that runs until stopped, in its own process group, its output in ``log``."""
        proc = subprocess.Popen(
            ["bash", "-c", f"exec {command}"], env=self.env, cwd=self.cwd, start_new_session=True,
            stdout=open(log, "w"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        self.background.append(proc)
        return proc
