"""``mtlpose-report`` (and ``python -m mtlpose.sweep.report``): the report of one sweep, rebuilt from
MLflow; by default the experiment's latest."""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from mtlpose import runs
from mtlpose.paths import CONF
from mtlpose.record import store, tracking
from mtlpose.sweep.report import build

__all__ = ["app"]


@hydra.main(config_path=str(CONF), config_name="report", version_base="1.3")
def app(cfg: DictConfig) -> None:
    client = store.client_for(cfg.tracking.uri)
    exp = client.get_experiment_by_name(cfg.tracking.experiment_name)
    if exp is None:
        raise SystemExit(f"no experiment {cfg.tracking.experiment_name!r} in {cfg.tracking.uri}")
    parent = cfg.parent_run_id or tracking.latest_parent(client, exp.experiment_id)
    if parent is None:
        raise SystemExit(f"experiment {cfg.tracking.experiment_name!r} has no sweep runs yet")
    sweep_id = client.get_run(parent).data.tags.get(runs.SWEEP_ID, parent)
    out = Path(
        cfg.out_dir or Path(cfg.paths.output_root) / "reports" / cfg.tracking.experiment_name / sweep_id
    )
    build(client, exp.experiment_id, parent, out, log_to_parent=cfg.log_to_parent)
    print((out / runs.REPORT_MD).read_text())
    print(f"report written to {out}")
