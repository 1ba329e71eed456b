"""The names a run writes and a report reads: metric keys, test sets, the run's files and
artifacts, the per-image table, the tags and the sweep's environment variables. Training writes
through these names and the sweep, the report and the UI read through them, so a name changes here
and nowhere else (``conf/callbacks/default.yaml`` spells the epoch curve's file and the checkpoint
folder too; ``tests/test_runs.py`` holds them equal). Names other programs define stay with the
module that uses them: MLflow's environment variables, ``CUDA_VISIBLE_DEVICES``
(:mod:`mtlpose.sweep.gpus`), SLURM's (:mod:`mtlpose.sweep.ranks`). The signals that stop a sweep
are :data:`mtlpose.sweep.lifecycle.STOP_SIGNALS`.

A run tests each task on every test set: ``test`` (one test set) or ``test/<domain>`` (named
domains, SPEED+: ``test/lightbox``, ``test/sunlamp``). An *output* is a task code on a test set:
``<code>`` (``P``) or ``<domain>/<code>`` (``lightbox/P``); its metrics are
``test/<output>/<metric>`` (``test/lightbox/P/speed_median``). The references scored before
training sit beside them: the label prior (``prior/[<domain>/]<metric>``, one per test set, as it
ignores the tasks) and the untrained network (``untrained/<output>/<metric>``).

Nothing here imports torch or MLflow: the report's command starts without them.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

__all__ = [  # every name another module reads (tests/test_runs.py checks)
    "ACTING_SHARE",
    "BOUNDS",
    "CHECKPOINTS_DIR",
    "CODE_HASH",
    "CONFIG_ARTIFACT",
    "CONFIG_HASH",
    "CONFIG_PARAMS",
    "Cell",
    "DATA_CHANGED",
    "DATA_HASH",
    "EPOCHS_FILE",
    "ERROR",
    "ERROR_ARTIFACT",
    "EVAL_DIR",
    "FAILURE_ROT_RAD",
    "FIGURES_DIR",
    "FIXED_WEIGHTS",
    "FRONT_ENV",
    "FRONT_KIND",
    "FRONT_OF",
    "GIT_SHA",
    "GRID",
    "HELD_FROM",
    "HELD_OF",
    "KIND",
    "LAST_CHECKPOINT",
    "LAUNCHER_ENV",
    "METRICS_FILE",
    "PARAM_BACKBONE_WEIGHTS",
    "PARAM_IMAGES",
    "PARAM_POSES",
    "PARENT",
    "PARENT_ENV",
    "PER_IMAGE",
    "PER_IMAGE_ARTIFACT",
    "PRIOR",
    "PROFILE",
    "PROFILE_NOTE",
    "QUALITATIVE",
    "REPORT_DIR",
    "REPORT_HTML",
    "REPORT_MD",
    "RESUMED_FROM_EPOCH",
    "REUSED_FROM",
    "RUN_ID_FILE",
    "RUN_NAME",
    "SEED",
    "SINGLE_TASK",
    "SPEED_MEDIAN",
    "STEPS",
    "STOP_AFTER",
    "SWEEP_DIR",
    "SWEEP_ENV",
    "SWEEP_ID",
    "SWEEP_KIND",
    "SWEEP_WALL",
    "StatusLine",
    "TASKS",
    "TASK_META",
    "TEST_DOMAINS",
    "UNTRAINED",
    "WEIGHTING",
    "WEIGHTS",
    "bound_keys",
    "domain_prefix",
    "failure_speed",
    "format_weights",
    "grid_tag",
    "is_test_key",
    "is_test_split",
    "output",
    "output_code",
    "outputs",
    "per_image_column",
    "pose_outputs",
    "prior_key",
    "read_rows",
    "read_task_meta",
    "read_weights",
    "reference_key",
    "reported",
    "split_domain",
    "split_domains",
    "task_meta",
    "test_key",
    "test_split",
    "untrained_key",
    "weight_key",
    "write_rows",
]

TEST = "test"
SPEED_MEDIAN = "speed_median"  # a pose output's headline: what the grid compares
STEPS = "train/steps"  # the optimiser steps a run trained
CODE_HASH, DATA_HASH = "code_hash", "data_hash"  # what trained a run, on what: reuse needs both equal
ACTING_SHARE = "weight/acting_share"  # the share of steps at which a strategy's weights were not uniform

SWEEP_WALL = "sweep/wall_s"  # a parent run's metric: the launch's wall seconds

# -- the run's folder and artifacts -------------------------------------------------------------

EVAL_DIR = "eval"  # the run's artifact folder of test outputs
FIGURES_DIR = "figures"  # the run's artifact folder of figures (the qualitative one)
PER_IMAGE = "test_per_image.csv"  # in the run's output folder
PER_IMAGE_ARTIFACT = f"{EVAL_DIR}/{PER_IMAGE}"
METRICS_FILE = "metrics.json"  # the test metrics, in the run's output folder and EVAL_DIR
EPOCHS_FILE = "epochs.csv"  # the epoch curve, in the run's output folder and EVAL_DIR (conf/callbacks)
QUALITATIVE = "qualitative.png"  # the figure of the first test batch, in FIGURES_DIR
WEIGHTS = Path("model") / "weights.pt"  # a finished run's weights: in its output folder or as its artifact
CHECKPOINTS_DIR = "checkpoints"  # the resume point's folder in the run's output folder (conf/callbacks)
LAST_CHECKPOINT = Path(CHECKPOINTS_DIR) / "last.ckpt"  # Lightning's save_last: what a run resumes from
RUN_ID_FILE = "mlflow_run_id.txt"  # in the run's output folder, beside checkpoints/: resume logs there
CONFIG_ARTIFACT = "config/config.yaml"  # the run's resolved config
ERROR_ARTIFACT = "error.txt"  # a FAILED run's traceback
REPORT_DIR = "report"  # the report's folder: in the sweep's output folder and on the parent run
REPORT_MD, REPORT_HTML = "report.md", "report.html"  # the report's page, in REPORT_DIR

# -- the run's params the report reads (its header: what a sweep trained) --------------------------
# conf/callbacks/default.yaml writes the config's (tests/test_runs.py holds them equal), and
# mtlpose.data.format.describe the dataset's; mtlpose.training.callbacks adds the backbone's weights.

PARAM_POSES, PARAM_IMAGES = "data/poses", "data/images"  # the dataset's (its render settings)
PARAM_BACKBONE_WEIGHTS = "backbone_weights"  # where the backbone's weights came from
CONFIG_PARAMS = ("data_root", "image_size", "backbone", "freeze", "epochs", "batch_size", "lr")


# -- test sets and outputs ---------------------------------------------------------------------


def test_split(domain: str = "") -> str:
    """The name of a test set (and its metrics' prefix): ``test``, or ``test/<domain>``."""
    return f"{TEST}/{domain}" if domain else TEST


def is_test_split(split: str) -> bool:
    return split.split("/")[0] == TEST


def split_domain(split: str) -> str:
    """The domain of a test set (``test/lightbox``: ``lightbox``); "" for the one test set."""
    return split.partition("/")[2]


def domain_prefix(split: str) -> str:
    """What a test set's outputs start with: "" for ``test``, ``<domain>/`` for ``test/<domain>``."""
    domain = split_domain(split)
    return f"{domain}/" if domain else ""


def split_domains(tag: str | None) -> list[str]:
    """The domains of a ``test_domains`` tag (comma-separated; "" or missing: none)."""
    return [d for d in (tag or "").split(",") if d]


def output(code: str, domain: str = "") -> str:
    """A task's output on a test set: ``<code>`` or ``<domain>/<code>``."""
    return f"{domain}/{code}" if domain else code


def outputs(codes: Sequence[str], domains: Sequence[str] = ()) -> list[str]:
    """The outputs of task codes on every test set, the domains of one code side by side."""
    return [output(c, d) for c in codes for d in domains] if domains else list(codes)


def pose_outputs(meta: Mapping[str, Mapping], domains: Sequence[str] = ()) -> list[str]:
    """:func:`outputs` of the tasks that produce a pose (``meta``: a ``task_meta`` tag, read)."""
    return outputs([c for c, m in meta.items() if m.get("pose")], domains)


def output_code(out: str) -> str:
    """The task code of an output (``lightbox/H``: ``H``)."""
    return out.rpartition("/")[2]


# -- metric keys ------------------------------------------------------------------------------


def is_test_key(key: str) -> bool:
    """Whether a metric is a test score (``test/...``)."""
    return key.startswith(f"{TEST}/")


def test_key(out: str, metric: str = SPEED_MEDIAN) -> str:
    """A test metric of an output: ``test/<output>/<metric>``."""
    return f"{TEST}/{out}/{metric}"


BOUNDS = (f"{SPEED_MEDIAN}_lo", f"{SPEED_MEDIAN}_hi")  # the median's 95 % interval (the report logs it)


def bound_keys(out: str) -> tuple[str, str]:
    """The metrics of the bounds of an output's median interval (the report logs them on each run)."""
    return test_key(out, BOUNDS[0]), test_key(out, BOUNDS[1])


PRIOR, UNTRAINED = "prior", "untrained"  # the reference scores: the label prior, the untrained network


def reference_key(kind: str, key: str) -> str:
    """A reference score as logged: ``<kind>/<key>``, ``kind`` PRIOR or UNTRAINED, ``key`` as a test
    set's scores name it (``[<domain>/]<metric>`` for the prior, ``[<domain>/]<code>/<metric>`` for the
    untrained network)."""
    if kind not in (PRIOR, UNTRAINED):
        raise ValueError(f"reference kind must be {PRIOR!r} or {UNTRAINED!r}, got {kind!r}")
    return f"{kind}/{key}"


def prior_key(out: str, metric: str = SPEED_MEDIAN) -> str:
    """The label prior's metric on an output's test set (``prior/<domain>/...`` for a domain's)."""
    domain = out.rpartition("/")[0]
    return reference_key(PRIOR, f"{domain}/{metric}" if domain else metric)


def untrained_key(out: str, metric: str = SPEED_MEDIAN) -> str:
    """The untrained network's metric on an output (``untrained/[<domain>/]<code>/<metric>``)."""
    return reference_key(UNTRAINED, f"{out}/{metric}")


def weight_key(code: str, epoch: bool = True) -> str:
    """A task's weight: the epoch's mean (``weight/<code>_epoch``) or every step's (``weight/<code>``)."""
    return f"weight/{code}_epoch" if epoch else f"weight/{code}"


def reported(key: str) -> bool:
    """Whether the report reads a run's metric: test scores, references, steps, the epoch weights."""
    return (
        is_test_key(key)
        or key.startswith(("prior/", "untrained/", STEPS))
        or (key.startswith("weight/") and key.endswith(("_epoch", "acting_share")))
    )


# A failed pose (too few keypoints for PnP) scores as the worst rotation and a zero translation; the
# tasks score it with this value (mtlpose.tasks.base), the report recognises it through failure_speed.
FAILURE_ROT_RAD = math.pi


def failure_speed() -> float:
    """The SPEED of a failed image: the worst rotation (:data:`FAILURE_ROT_RAD`) and a zero
    translation, whose relative error is 1. A median equal to it: most images failed."""
    return FAILURE_ROT_RAD + 1.0


# -- the per-image table ---------------------------------------------------------------------


def per_image_column(out: str, metric: str = "speed") -> str:
    """An output's column in :func:`read_rows`' table (``lightbox/H/speed``)."""
    return f"{out}/{metric}"


def write_rows(path: Path, sets: Mapping[str, tuple[Sequence[Mapping], Sequence]]) -> None:
    """The per-image test CSV: one row per image (``filename``, ``index``, ``<code>/<metric>``...),
    with a ``domain`` column after the filename when the test has named domains.

    Args:
        sets: {test set (:func:`test_split`): (its rows, its records)}.
    """
    rows = [
        {
            "filename": records[r["index"]].filename,
            **({"domain": split_domain(s)} if split_domain(s) else {}),
            **r,
        }
        for s, (set_rows, records) in sets.items()
        for r in set_rows
    ]
    if not rows:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def read_rows(path: str | Path):
    """The per-image test CSV of :func:`write_rows` as a DataFrame indexed by filename; with test
    domains indexed by (domain, filename), each domain's columns prefixed ``<domain>/`` (so
    ``lightbox/H/speed`` is H's SPEED on lightbox, NaN on the other domains' rows)."""
    import pandas as pd

    df = pd.read_csv(path)
    if "domain" not in df:
        return df.set_index("filename").sort_index()
    parts = {
        d: g.drop(columns="domain").set_index("filename").add_prefix(f"{d}/") for d, g in df.groupby("domain")
    }
    return pd.concat(parts, names=["domain"]).sort_index()


# -- tags ------------------------------------------------------------------------------------

KIND = "kind"  # a sweep's parent run: kind=sweep (a front launch's: kind=front)
SWEEP_KIND = "sweep"
FRONT_KIND = "front"  # a launch that adds the fixed-weight front to a grid sweep (FRONT_OF)
SWEEP_ID = "sweep_id"
PARENT = "mlflow.parentRunId"
RUN_NAME = "mlflow.runName"
# a cell's (Cell.tags)
TASKS, WEIGHTING, SEED, PROFILE = "tasks", "weighting", "seed", "profile"
SINGLE_TASK = "single_task"
CONFIG_HASH = "config_hash"  # what a relaunch finds a FINISHED run of the same config by
TASK_META = "task_meta"
TEST_DOMAINS = "test_domains"
PROFILE_NOTE = "profile_note"
STOP_AFTER = "stop_after"
FIXED_WEIGHTS = "fixed_weights"  # a fixed-weight cell's weights (weighting=static): "P=1,H=0.25"
HELD_OF = "held_of"  # a held-fixed twin: the strategy whose cell's mean weights it trains with
HELD_FROM = "held_from"  # ... and that cell's run (the one that trained)
REUSED_FROM = "reused_from"
RESUMED_FROM_EPOCH = "resumed_from_epoch"
ERROR = "error"
GIT_SHA = "git_sha"
# a parent's
GRID = "grid"  # the sweep= choice
SWEEP_DIR = "sweep_dir"
DATA_CHANGED = "data_changed"  # the dataset changed under the running sweep
FRONT_OF = "front_of"  # a front launch's: the grid sweep's parent run its cells are reported with


def format_weights(weights: Mapping[str, float]) -> str:
    """A fixed-weight cell's weights as its tag spells them: ``P=1,H=0.25`` (in task order)."""
    return ",".join(f"{code}={float(w):g}" for code, w in weights.items())


def read_weights(tag: str) -> dict[str, float]:
    """The weights of a :func:`format_weights` tag."""
    return {k: float(v) for k, v in (item.split("=", 1) for item in tag.split(",") if item)}


def grid_tag(key: str) -> str:
    """The parent's tag of the values a grid sweeps ``key`` over, in its order (``grid/weighting``)."""
    return f"grid/{key}"


def task_meta(tasks) -> str:
    """The ``task_meta`` tag of task objects (or classes): {code: {name, pose, headline,
    higher_is_better}}, what the report and the UI know of a run's tasks."""
    return json.dumps(
        {
            t.code: {
                "name": t.name,
                "pose": t.produces_pose,
                "headline": t.headline,
                "higher_is_better": t.higher_is_better,
            }
            for t in tasks
        }
    )


def read_task_meta(tag: str | None) -> dict[str, dict]:
    return json.loads(tag or "{}")


@dataclass(frozen=True)
class Cell:
    """The identity of one grid cell, and its tags."""

    name: str
    tasks: str
    weighting: str
    seed: int
    profile: str
    single_task: bool
    config_hash: str
    task_meta: str = "{}"
    note: str = ""
    test_domains: str = ""  # comma-separated, when the test has named domains (SPEED+)
    stop_after: str = ""  # a check cell: the share of the schedule it trains (cfg.stop_after)
    code_hash: str = ""  # the training code's sources (mtlpose.record.identity.code_hash)
    data_hash: str = ""  # the dataset's labels and settings (mtlpose.data.format.fingerprint)
    fixed_weights: str = ""  # a fixed-weight cell's weights, "P=1,H=0.25" (format_weights)
    held_of: str = ""  # a held-fixed twin's strategy
    held_from: str = ""  # ... and the run whose mean weights it holds

    def tags(self) -> dict[str, str]:
        tags = {
            RUN_NAME: self.name,
            TASKS: self.tasks,
            WEIGHTING: self.weighting,
            SEED: str(self.seed),
            PROFILE: self.profile,
            SINGLE_TASK: str(self.single_task).lower(),
            CONFIG_HASH: self.config_hash,
            TASK_META: self.task_meta,
        }
        if self.note:  # a tag, not a param: params are cut at 250 characters
            tags[PROFILE_NOTE] = self.note
        if self.test_domains:
            tags[TEST_DOMAINS] = self.test_domains
        if self.stop_after:
            tags[STOP_AFTER] = self.stop_after
        if self.code_hash:
            tags[CODE_HASH] = self.code_hash
        if self.data_hash:
            tags[DATA_HASH] = self.data_hash
        for key, value in (
            (FIXED_WEIGHTS, self.fixed_weights),
            (HELD_OF, self.held_of),
            (HELD_FROM, self.held_from),
        ):
            if value:
                tags[key] = value
        return tags

    @property
    def pose_outputs(self) -> list[str]:
        """The cell's pose outputs (``P``, ``lightbox/H``), from its tags' values."""
        return pose_outputs(read_task_meta(self.task_meta), split_domains(self.test_domains))


# -- a job's status line in the sweep folder --------------------------------------------------


class StatusLine(TypedDict, total=False):
    """A job's status line (``<sweep folder>/.cells/<parent run>/<job>.json``): the job writes it as
    it ends (for a SLURM job lost before it could, the launcher does), the sweep's console reads it
    (tests/test_runs.py holds the writers and the reader to these keys)."""

    job: int  # the job's number in the launch
    status: str  # FINISHED, FAILED, KILLED, REUSED or SKIPPED
    name: str  # the cell's run name
    run_id: str
    note: str  # why it failed, was killed or was not trained
    heads: dict  # pose output -> (median, lo, hi)
    wall_s: float
    retrained: str  # why a cell that could have been reused trained again
    resumed_from_epoch: int


# -- the sweep's environment variables --------------------------------------------------------
# The launching process sets them for its jobs (mtlpose.sweep.launch_hooks); launchers that start
# workers later inherit them.

SWEEP_ENV = "MTLPOSE_SWEEP_ID"  # the sweep's id: jobs find their parent run by it
PARENT_ENV = "MTLPOSE_SWEEP_PARENT"  # the parent run of this launch
LAUNCHER_ENV = "MTLPOSE_SWEEP_PID"  # "<host>:<pid>:<start time>" of the launching process
FRONT_ENV = "MTLPOSE_FRONT_OF"  # a front launch's grid sweep (parent run): where twins find their cells
