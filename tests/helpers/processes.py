"""Processes of the tests: those a test started (found through /proc), free loopback ports, and a
process made a DDP rank."""

import json
import logging
import os
import socket
import subprocess
import sys
from pathlib import Path

import torch


def session_processes(sid: int) -> list[str]:
    """The live processes of session ``sid`` (the sweep and everything it started): 'pid cmdline'."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            stat = (p / "stat").read_text()
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode()[:120]
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[3]) == sid and fields[0] not in ("Z", "X"):
            out.append(f"{p.name} {cmd}")
    return out


def free_ports(n: int) -> list[int]:
    """``n`` distinct loopback ports free now (bound together, then released for the caller)."""
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def as_rank(rank: int, world: int, port: int) -> None:
    """Make this process rank ``rank`` of ``world`` CPU processes of one node, as SLURM's tasks are
    started (Lightning then starts no processes itself): its environment, one thread, Lightning's
    rank messages quiet."""
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        WORLD_SIZE=str(world),
        NODE_RANK="0",
        LOCAL_RANK=str(rank),
    )
    torch.set_num_threads(1)
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)


def fresh_modules(code: str, loaded: str) -> list[str]:
    """The modules a fresh interpreter holds after running ``code``, of those for which the Python
    expression ``loaded`` (of the module name ``m``) is true: what an import drags in, measured where
    no earlier test has imported anything."""
    script = f"import json, sys\n{code}\nprint(json.dumps(sorted(m for m in sys.modules if {loaded})))"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])
