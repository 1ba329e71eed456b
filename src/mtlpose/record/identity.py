"""A run's cell: which grid cell a resolved config is, and the code and data it ran on.

A *cell* is one (task configuration, weighting strategy, seed, profile). Its identity is the hash of
its resolved config without the keys that do not change results (paths, tracking, sweep); for a
single-task configuration the weighting is dropped too, since every strategy reduces to weight 1 —
so P and H train once per grid however many strategies the grid lists. Its tags
(:class:`mtlpose.runs.Cell`) say what the task objects are (``task_meta``), which is what the
report reads.
"""

from __future__ import annotations

import functools
import hashlib
import json
import subprocess
from collections.abc import Mapping
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from mtlpose import runs

__all__ = ["VOLATILE_KEYS", "cell_of", "code_hash", "data_domains", "data_hash", "git_sha", "hydra_choices"]

# keys that do not change results: where things go, how the run is recorded and named
VOLATILE_KEYS = ("paths", "tracking", "sweep", "callbacks", "run_name", "profile_note", "reuse")


def git_sha(root: str | Path) -> str:
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@functools.cache
def code_hash(package: Path | None = None) -> str:
    """The identity of the code that trains: a hash of the package's Python sources as this process
    runs them (``src/mtlpose``, the renderer aside: what it changes reaches training through the
    data's fingerprint). Read from the files, not from git: it holds for an installed package, a
    cluster node without the repository, and uncommitted changes alike."""
    root = Path(package or Path(__file__).resolve().parents[1])
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def data_hash(data_cfg) -> str:
    """The fingerprint of a run's dataset (:func:`mtlpose.data.format.fingerprint`); "" without one."""
    from mtlpose.data.format import fingerprint

    if data_cfg is None or not data_cfg.get("root") or not Path(str(data_cfg.root)).is_dir():
        return ""
    extra = (Path(str(data_cfg.keypoints_path)),) if data_cfg.get("keypoints_path") else ()
    return fingerprint(Path(str(data_cfg.root)), extra)


def data_domains(data_cfg) -> list[str]:
    """The named test domains of a ``cfg.data`` (``data.test`` a mapping), else []."""
    test = data_cfg.get("test") if data_cfg is not None else None
    return list(test) if isinstance(test, Mapping) else []


def hydra_choices() -> dict[str, str]:
    """Hydra's runtime choices of the current app ({} outside one)."""
    from hydra.core.hydra_config import HydraConfig

    return dict(HydraConfig.get().runtime.choices) if HydraConfig.initialized() else {}


def config_hash(cfg: DictConfig) -> str:
    """The hash of the keys of a resolved config that change results."""
    data = OmegaConf.to_container(cfg, resolve=True)
    for k in VOLATILE_KEYS:
        data.pop(k, None)
    if len(cfg.tasks) == 1:
        data.pop("weighting", None)
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def cell_of(cfg: DictConfig, choices: dict[str, str] | None = None) -> runs.Cell:
    """The cell a resolved job config describes (``choices``: Hydra's runtime choices)."""
    from mtlpose.tasks.base import build_tasks

    choices = hydra_choices() if choices is None else choices
    tasks = build_tasks(cfg.get("tasks") or {})
    weighting = cfg.get("weighting") or {}
    fixed = weighting.get("weights") if len(tasks) > 1 else None  # a fixed-weight strategy's (static)
    return runs.Cell(
        name=str(cfg.get("run_name") or "run"),
        tasks=choices.get("tasks", "custom"),
        weighting=choices.get("weighting", "custom"),
        seed=int(cfg.get("seed", 0)),
        profile=choices.get("experiment", "custom"),
        single_task=len(cfg.tasks) == 1,
        config_hash=config_hash(cfg),
        task_meta=runs.task_meta(tasks),
        note=str(cfg.get("profile_note") or ""),
        test_domains=",".join(data_domains(cfg.get("data"))),
        stop_after=str(cfg.get("stop_after") or ""),
        code_hash=code_hash(),
        data_hash=data_hash(cfg.get("data")),
        fixed_weights=runs.format_weights({t.code: fixed.get(t.code, 1.0) for t in tasks}) if fixed else "",
        held_of=str(weighting.get("of") or ""),
        held_from=str(weighting.get("source") or ""),
    )
