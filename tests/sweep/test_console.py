"""The sweep's console: job count, one line per finished job, the ETA from the cells that trained."""

import io
import json

from mtlpose.sweep import console


def test_job_count_is_the_grid_narrowed_by_the_command_line():
    params = {"tasks": "p,h,phbs,pbs,phs,phb,ph,pb,ps,hb,hs,hsb", "weighting": "ew,rlw,dwa,gradnorm"}
    grid = {"params": params}
    assert console.count_jobs(grid, []) == 48
    assert console.count_jobs(grid, ["tasks=p,ph", "weighting=ew,dwa"]) == 4
    assert console.count_jobs(grid, ["seed=0,1,2"]) == 144
    assert console.count_jobs({}, ["tasks=ph"]) == 1
    extra = [{"match": {"tasks": "ph", "weighting": "ew"}, "set": ["seed=1"]}]
    assert console.count_jobs({"params": params, "extra": extra}, []) == 49
    assert console.count_jobs({"params": params, "extra": extra}, ["tasks=p,h"]) == 8  # no ph: no extra


def _cell(folder, job, **fields):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{job}.json").write_text(json.dumps({"job": job, **fields}))


def test_lines_say_what_each_job_did_and_the_eta_counts_trained_cells(tmp_path):
    out = io.StringIO()
    progress = console.Progress(tmp_path, total=5, parallel=2, out=out)
    folder = tmp_path / console.CELLS_DIR
    _cell(folder, 0, name="p-ew-s0", status="FINISHED", wall_s=60.0, heads={"P": [0.7, 0.65, 0.78]})
    progress.poll()
    _cell(folder, 1, name="p-rlw-s0", status="SKIPPED", wall_s=0.1, note="the same cell runs in this sweep")
    _cell(folder, 2, name="ph-ew-s0", status="FAILED", wall_s=3.0, note="KeyError: 'mask'")
    progress.poll()
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("[1/5] p-ew-s0") and "1 min 00 s" in lines[0]
    assert "P 0.700 [0.650, 0.780]" in lines[0]
    assert "ETA 2 min 00 s" in lines[0]  # 4 jobs left x 60 s / 2 at a time
    assert "skipped" in lines[1] and "FAILED" in lines[2] and "KeyError: 'mask'" in lines[2]
    assert "ETA 32 s" in lines[2]  # 2 left x mean(60, 3) / 2 = 31.5 s
    assert progress.stop() == {"FINISHED": 1, "SKIPPED": 1, "FAILED": 1}
    assert len(out.getvalue().splitlines()) == 3  # nothing printed twice


def test_summary_counts_a_launch_without_a_finished_cell():
    """A sweep stopped before any cell finished: every job killed, none trained (no KeyError)."""
    assert console.summary({"KILLED": 2}) == (2, 2, "0 trained, 2 killed")
    assert console.summary({"FINISHED": 3, "REUSED": 1, "SKIPPED": 2})[:2] == (4, 0)
