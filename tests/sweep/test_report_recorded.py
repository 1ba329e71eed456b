"""The report of a recorded store, against the report it gave when it was recorded.

``recorded/store.json`` holds two sweeps' runs (tags, params, final metrics, times, status and
artifacts: the per-image CSVs, a qualitative figure): a grid with two seeds of some configurations,
an early-stopped check cell, a reused cell, a failed cell and a head whose median is the failure
value; and a SPEED+ sweep with two test domains. ``recorded/<sweep>/`` holds what the report wrote
from them: ``report.md`` (compared as text, exactly), the CSV files (compared as tables, floats
within 1e-9) and the list of files (the figures' pixels are not compared). Run ids are MLflow's,
new at each replay: the outputs are compared with the recorded ids put back. After a deliberate
change to the report: ``make goldens`` regenerates ``recorded/<sweep>/`` (read its diff).
"""

import io
import json

import pandas as pd
import pytest

from mtlpose import runs
from mtlpose.sweep import report
from tests.sweep.recorded.replay import PARENTS, RECORDED, recorded_ids, replay


@pytest.fixture(scope="module")
def replayed(store):
    _, client = store
    exp_id, ids = replay(client, json.loads((RECORDED / "store.json").read_text()))
    return client, exp_id, ids


@pytest.mark.parametrize("sweep", sorted(PARENTS))
def test_the_report_of_a_recorded_store_is_as_recorded(sweep, replayed, tmp_path):
    client, exp_id, ids = replayed
    rep = report.build(client, exp_id, ids[PARENTS[sweep]], tmp_path)
    expected = RECORDED / sweep
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == (expected / "files.txt").read_text().split()
    assert recorded_ids((tmp_path / "report.md").read_text(), ids) == (expected / "report.md").read_text()
    for name in (f for f in files if f.endswith(".csv")):
        text = (tmp_path / name).read_text()
        if not text.strip():
            assert not (expected / name).read_text().strip(), name
            continue
        got = pd.read_csv(io.StringIO(recorded_ids(text, ids)))
        want = pd.read_csv(expected / name)
        # cells.csv: its metric columns are in name order now (they were in the order MLflow listed them)
        pd.testing.assert_frame_equal(
            got, want, check_exact=False, rtol=1e-9, atol=0, check_like=name == "cells.csv", obj=name
        )
    # logged back: the files onto the parent, each cell's interval beside its median
    logged = {a.path for a in client.list_artifacts(ids[PARENTS[sweep]], "report")}
    assert logged == {f"report/{f}" for f in files}
    for r in rep.cells[rep.cells.status == "FINISHED"].itertuples():
        m = client.get_run(r.run_id).data.metrics
        for head in report.pose_heads(rep.cells):
            if runs.test_key(head) in m:
                lo, hi = (m[k] for k in runs.bound_keys(head))
                assert lo <= round(m[runs.test_key(head)], 3) <= hi
