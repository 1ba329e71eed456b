"""Launching real sweeps (``mtlpose-train -m``) and reading back the MLflow runs they record."""

import os
import subprocess
import sys
from pathlib import Path

from mtlpose.record import tracking
from mtlpose.record.store import experiment_id
from tests.helpers.overrides import TINY_MODEL

TRAIN = str(Path(sys.executable).parent / "mtlpose-train")
TINY = [
    *TINY_MODEL,
    "trainer.max_epochs=1",
    "trainer.check_val_every_n_epoch=1",  # the quick profile validates every third epoch
    "++trainer.limit_train_batches=2",
    "data.batch_size=4",
    "tracking.log_model=false",
    "hydra.sweeper.extra=[]",  # the grid alone; test_sweep.py's grid test runs them
]

# The paper profile shrunk to a CPU: sizes and the device, nothing else of the profile changes
# (tests/sweep/test_paper.py; docs/clusters.md's commands, tests/helpers/docs.py)
PAPER_SHRUNK = [
    "trainer.accelerator=cpu",
    "model.backbone.name=test_efficientnet",
    "model.neck.width=16",
    "model.neck.depth=1",
    "image_size=64",
    "trainer.max_epochs=3",
    "++trainer.limit_train_batches=2",
    "data.batch_size=4",
    "data.num_workers=0",
]


def launch(sweep_dir, uri, *overrides, grid="quick", extra=TINY, env=None, rc=0):
    """``mtlpose-train -m`` of a grid into ``sweep_dir``, tracked in ``uri``; its console. Asserts its
    exit status ``rc`` (1: a sweep with a FAILED cell)."""
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri, **(env or {})}
    env.pop("MTLPOSE_SWEEP_ID", None)
    cmd = [
        TRAIN,
        "-m",
        f"sweep={grid}",
        f"hydra.sweep.dir={sweep_dir}",
        "tracking.experiment_name=it",
        *extra,
        *overrides,
    ]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == rc, out.stdout[-3000:] + out.stderr[-5000:]
    return out.stdout + out.stderr


def sweep_runs(client, sweep_id):
    exp_id = experiment_id(client, "it")
    parent = tracking.find_parent(client, exp_id, sweep_id)
    assert parent, f"no parent run for {sweep_id}"
    return client.get_run(parent), {
        f"{r.data.tags['tasks']}-{r.data.tags['weighting']}": r
        for r in tracking.children(client, exp_id, parent)
    }


def runs_by_name(client, sweep_id):
    """The parent run of a sweep and its cells by name: the run name (``ph-ew-s1``,
    ``ph-ew-s0-stop34``) less the strategy of a single-task cell (``h-s0``), which is named after
    whichever strategy listing it started first."""
    parent, _ = sweep_runs(client, sweep_id)
    kids = tracking.children(client, experiment_id(client, "it"), parent.info.run_id)

    def name(r):
        if r.data.tags["single_task"] != "true":
            return r.info.run_name
        return r.info.run_name.replace(f"-{r.data.tags['weighting']}-", "-", 1)

    named = {name(r): r for r in kids}
    assert len(named) == len(kids), sorted(r.info.run_name for r in kids)  # no cell trained twice
    return parent, named
