"""The processes a test started, found through /proc."""

from pathlib import Path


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
