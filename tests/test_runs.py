"""The names a run writes and a report reads (mtlpose.runs): spelled as the MLflow store holds them."""

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from omegaconf import OmegaConf

import mtlpose
from mtlpose import runs
from mtlpose.paths import compose
from mtlpose.tasks.base import pose_metrics
from tests.helpers.processes import fresh_modules

SRC = Path(mtlpose.__file__).parent


def test_test_and_reference_keys_per_output_and_domain():
    assert runs.test_key("H") == "test/H/speed_median"
    assert runs.test_key("lightbox/P", "speed_iqr") == "test/lightbox/P/speed_iqr"
    assert runs.bound_keys("P") == ("test/P/speed_median_lo", "test/P/speed_median_hi")
    # the label prior scores labels, so it has no task code: one key per test set
    assert runs.prior_key("H") == runs.prior_key("P") == "prior/speed_median"
    assert runs.prior_key("sunlamp/H") == "prior/sunlamp/speed_median"
    assert runs.untrained_key("sunlamp/H") == "untrained/sunlamp/H/speed_median"
    assert runs.reference_key(runs.PRIOR, "sunlamp/speed_median") == runs.prior_key("sunlamp/P")


def test_an_unknown_reference_kind_is_refused_by_name():
    with pytest.raises(ValueError, match="'prior' or 'untrained', got 'baseline'"):
        runs.reference_key("baseline", "speed_median")


def test_the_failure_value_is_what_the_tasks_score_a_failed_image():
    """Failed images, whatever was predicted for them, as the tasks score them: SPEED failure_speed()."""
    n = 3
    labels = {
        "q": torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]]),
        "t": torch.tensor([[0.0, 0.0, 5.0], [0.3, -0.2, 9.0], [1.0, 0.0, 20.0]]),
    }
    guess_R, guess_t = torch.eye(3).expand(n, 3, 3), torch.ones(n, 3)
    scores = pose_metrics(guess_R, guess_t, torch.zeros(n, dtype=torch.bool), labels)
    assert scores["failure"].tolist() == [1.0] * n
    assert np.allclose(scores["speed"], runs.failure_speed())
    assert math.isclose(runs.failure_speed(), math.pi + 1)  # the worst rotation, a zero translation


def test_the_names_module_imports_no_task_code_torch_or_mlflow():
    """Every call of the names module is made, in a fresh process, without task code or the heavy
    stack (the report's command starts without them); failure_speed included."""
    heavy = "m.split('.')[0] in ('torch', 'mlflow') or m.startswith(('mtlpose.tasks', 'mtlpose.model'))"
    assert fresh_modules("from mtlpose import runs\nruns.failure_speed()", heavy) == []


def test_all_lists_every_name_the_package_reads():
    used = set()
    for path in SRC.rglob("*.py"):
        text = path.read_text()
        used |= set(re.findall(r"\bruns\.([A-Za-z_]\w*)", text)) if "import runs" in text else set()
        for names in re.findall(r"from mtlpose\.runs import ([\w, ]+)", text):
            used |= {n.strip() for n in names.split(",")}
    assert used - set(runs.__all__) == set()
    assert all(hasattr(runs, n) for n in runs.__all__)


def test_the_callbacks_config_writes_where_the_run_reads():
    """conf/callbacks spells the epoch curve and the resume point's folder; the run reads runs'."""
    callbacks = OmegaConf.to_container(compose("train").callbacks, resolve=False)
    assert callbacks["epochs"]["path"] == f"${{paths.output_dir}}/{runs.EPOCHS_FILE}"
    ckpt = callbacks["checkpoint"]
    assert ckpt["dirpath"] == f"${{paths.output_dir}}/{runs.LAST_CHECKPOINT.parent}"
    assert ckpt["save_last"] and runs.LAST_CHECKPOINT.parent == Path(runs.CHECKPOINTS_DIR)
    assert ModelCheckpoint.CHECKPOINT_NAME_LAST + ModelCheckpoint.FILE_EXTENSION == runs.LAST_CHECKPOINT.name


def test_the_params_config_writes_every_param_the_report_reads(tmp_path):
    """conf/callbacks' params spell the config's params the report's header reads (runs'), and the
    dataset's description writes runs' names for a render's settings."""
    import json

    from mtlpose.data.format import RENDER_SETTINGS, describe

    params = OmegaConf.to_container(compose("train").callbacks, resolve=False)["params"]["params"]
    assert set(runs.CONFIG_PARAMS) <= set(params), set(runs.CONFIG_PARAMS) - set(params)
    settings = {"poses": {"mode": "random", "range_m": [3, 6]}, "num_images": 7, "write_resolution": 96}
    (tmp_path / RENDER_SETTINGS).write_text(json.dumps(settings))
    described = describe(tmp_path)
    assert described[runs.PARAM_POSES].startswith("random poses, 3-6 m")
    assert described[runs.PARAM_IMAGES] == "7 at 96 px"


def test_the_status_line_is_written_and_read_with_runs_keys():
    """Every key a job's status line is written with (the job, a lost SLURM job's launcher) and read
    by (the console, the launch) is one of :class:`mtlpose.runs.StatusLine`'s."""
    import ast

    keys = set(runs.StatusLine.__annotations__)
    sweep = SRC / "sweep"
    written, read = set(), set()
    for name in ("job.py", "slurm.py"):
        for node in ast.walk(ast.parse((sweep / name).read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "update":
                if getattr(node.func.value, "attr", getattr(node.func.value, "id", "")) == "status":
                    written |= {k.arg for k in node.keywords}
            if (
                isinstance(node, ast.Subscript)
                and getattr(node.value, "attr", getattr(node.value, "id", "")) == "status"
            ):
                if isinstance(node.slice, ast.Constant):
                    written.add(node.slice.value)
            if isinstance(node, ast.AnnAssign) and isinstance(node.value, ast.Dict):
                written |= {k.value for k in node.value.keys if isinstance(k, ast.Constant)}
    for node in ast.walk(ast.parse((sweep / "console.py").read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "get":
            if (
                getattr(node.func.value, "id", "") in ("cell", "c")
                and node.args
                and isinstance(node.args[0], ast.Constant)
            ):
                read.add(node.args[0].value)
    assert {"status", "run_id", "wall_s", "heads"} <= written and {"status", "heads", "name"} <= read, (
        written,
        read,
    )
    assert written - keys == set() and read - keys == set(), (written - keys, read - keys)
    assert runs.RESUMED_FROM_EPOCH in keys
