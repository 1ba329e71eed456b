"""The recorded store, replayed into a tracking store, and the report it gives written as the goldens.

``store.json`` holds two sweeps' runs (tags, params, final metrics, times, status and artifacts: the
per-image CSVs, a qualitative figure); ``<sweep>/`` holds what the report wrote from them, with the
recorded run ids put back. After a deliberate change to the report, regenerate the goldens with
``make goldens`` (``python -m tests.sweep.recorded.replay``) and read the diff before committing it.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

from mlflow.entities import Metric, Param

from mtlpose.record.store import client_for, experiment_id
from mtlpose.sweep import report

RECORDED = Path(__file__).parent
PARENTS = {"grid": "1" * 32, "domains": "2" * 32}


def replay(client, record: dict) -> tuple[str, dict[str, str]]:
    """The recorded runs in ``client``'s store, in their order (a parent before its children, a
    trained run before its reuse); returns the experiment and {recorded id: new id}."""
    exp_id = experiment_id(client, record["experiment"])
    ids: dict[str, str] = {}
    for r in record["runs"]:
        links = ("mlflow.parentRunId", "reused_from")  # run ids: the new ones
        tags = {k: ids.get(v, v) if k in links else v for k, v in r["tags"].items()}
        run_id = client.create_run(exp_id, start_time=r["start_time"], tags=tags).info.run_id
        ids[r["run_id"]] = run_id
        client.log_batch(
            run_id,
            metrics=[Metric(k, v, r["start_time"], 0) for k, v in r["metrics"].items()],
            params=[Param(k, v) for k, v in r["params"].items()],
        )
        with tempfile.TemporaryDirectory() as tmp:
            for path, text in r["artifacts"].items():
                f = Path(tmp) / path
                f.parent.mkdir(parents=True, exist_ok=True)
                f.write_text(text)
                client.log_artifact(run_id, str(f), str(Path(path).parent))
        client.set_terminated(run_id, r["status"], end_time=r["end_time"])
    return exp_id, ids


def recorded_ids(text: str, ids: dict[str, str]) -> str:
    """``text`` with the replayed run ids replaced by the recorded ones."""
    for old, new in ids.items():
        text = text.replace(new, old)
    return text


def regenerate(out: Path = RECORDED) -> None:
    """Write ``<sweep>/``: the report's text files with the recorded ids, and the list of its files."""
    from tests.helpers.stores import empty_store

    with tempfile.TemporaryDirectory() as tmp:
        client = client_for(empty_store(Path(tmp) / "mlflow.db"))
        exp_id, ids = replay(client, json.loads((RECORDED / "store.json").read_text()))
        for sweep, parent in PARENTS.items():
            built = Path(tmp) / sweep
            report.build(client, exp_id, ids[parent], built, log_to_parent=False)
            dest = out / sweep
            shutil.rmtree(dest, ignore_errors=True)
            dest.mkdir(parents=True)
            files = sorted(p.name for p in built.iterdir())
            (dest / "files.txt").write_text("\n".join(files) + "\n")
            for name in files:
                if name.endswith((".md", ".csv")):
                    (dest / name).write_text(recorded_ids((built / name).read_text(), ids))
            print(f"{dest}: {len(files)} files")


if __name__ == "__main__":
    regenerate(Path(sys.argv[1]) if len(sys.argv) > 1 else RECORDED)
