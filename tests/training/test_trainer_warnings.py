"""The project's trainers print no library warning on a machine with SLURM installed: Lightning's
SLURM detection warns in every trainer it builds when ``srun`` is on PATH but not used."""

import os
import warnings

import lightning as L
import pytest

from mtlpose.training.train import make_trainer

ARGS = dict(max_epochs=1, logger=False, enable_checkpointing=False, enable_progress_bar=False)


@pytest.fixture
def srun_on_path(tmp_path, monkeypatch):
    """A fake ``srun`` first on PATH, outside any SLURM job step."""
    srun = tmp_path / "bin" / "srun"
    srun.parent.mkdir()
    srun.write_text("#!/bin/sh\nexit 0\n")
    srun.chmod(0o755)
    monkeypatch.setenv("PATH", f"{srun.parent}{os.pathsep}{os.environ['PATH']}")
    for var in [v for v in os.environ if v.startswith("SLURM_")]:
        monkeypatch.delenv(var)


def _warnings(build) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        build(**ARGS)
    return [str(w.message) for w in caught]


def test_a_bare_lightning_trainer_warns_about_srun(srun_on_path):
    """The case the project's trainers are built for: Lightning itself warns here."""
    assert any("`srun` command is available" in m for m in _warnings(L.Trainer))


def test_the_projects_trainer_warns_nothing(srun_on_path):
    assert _warnings(make_trainer) == []
