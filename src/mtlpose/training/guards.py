"""Checks that refuse a run before it trains, with a message that says how to fix the config."""

from __future__ import annotations

from pathlib import Path

from mtlpose.paths import CONF

__all__ = ["TaskSetError", "check_tasks", "require_accelerator", "task_set_choices"]


class TaskSetError(ValueError):
    """The chosen task configuration cannot run (empty, or it needs labels the dataset lacks)."""


def task_set_choices(conf_dir: Path = CONF) -> list[str]:
    """The task configurations, ``conf/tasks/*.yaml`` stems (e.g. ``p``, ``ph``, ``phbs``)."""
    return sorted(p.stem for p in (Path(conf_dir) / "tasks").glob("*.yaml"))


def check_tasks(tasks, info, conf_dir: Path = CONF) -> None:
    """Fail before training if the task set is empty or needs labels the dataset does not have.

    Raises:
        TaskSetError: listing the valid configurations (those the dataset supports, if it is the data).
    """
    choices = task_set_choices(conf_dir)
    if not tasks:
        raise TaskSetError(f"no task selected: choose tasks=<configuration>, one of {' '.join(choices)}")
    lacking = {t.code: sorted(set(t.labels) - set(info.labels)) for t in tasks}
    lacking = {c: m for c, m in lacking.items() if m}
    if lacking:
        ok = [c for c in choices if not set(c.upper()) & set(lacking)]
        what = "; ".join(f"{c} needs {', '.join(m)}" for c, m in lacking.items())
        raise TaskSetError(
            f"the dataset lacks labels these tasks need ({what}). "
            f"Configurations it supports: {' '.join(ok)} (all: {' '.join(choices)})"
        )


def require_accelerator(trainer_cfg) -> None:
    """Placeholder until the accelerator check lands: accepts every trainer config."""
