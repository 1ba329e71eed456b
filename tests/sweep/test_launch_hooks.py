"""Launcher configs compose; subprocess DDP, a file store under a cluster launcher and GPU cells that
ask Ray for no GPU are refused; a stop records every cell."""

import pytest
from omegaconf import OmegaConf

from mtlpose.sweep.launch_hooks import refuse_file_store, refuse_subprocess_ddp
from mtlpose.sweep.ray_check import check_gpus
from tests.helpers.configs import compose_config


def _compose(*overrides):
    return compose_config("train", overrides, hydra=True)


def test_slurm_launcher_composes_with_gpu_settings():
    cfg = _compose(
        "sweep=paper",
        "hydra/launcher=slurm",
        "hydra.launcher.gpus_per_node=4",
        "hydra.launcher.tasks_per_node=4",
    )
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert (launcher.partition, launcher.gpus_per_node, launcher.tasks_per_node) == ("gpu", 4, 4)
    assert launcher.timeout_min > 0 and launcher.array_parallelism > 0
    assert cfg.hydra.sweeper.params.tasks.split(",") == "p,h,phbs,pbs,phs,phb,ph,pb,ps,hb,hs,hsb".split(",")
    assert cfg.hydra.callbacks.sweep._target_ == "mtlpose.sweep.launch_hooks.SweepCallback"


def test_grids_name_the_paper_configurations_and_seeds():
    quick = _compose("sweep=quick")
    seeds = _compose("sweep=seeds")
    params = OmegaConf.to_container(quick.hydra.sweeper.params)
    assert OmegaConf.to_container(seeds.hydra.sweeper.params) == {**params, "seed": "0,1,2"}
    assert seeds.tracking.experiment_name == "seeds"
    assert quick.hydra.runtime.choices["experiment"] == "quick" and quick.tracking.experiment_name == "quick"
    assert _compose("sweep=paper").hydra.runtime.choices["experiment"] == "paper"


def test_plain_ddp_is_refused_but_spawn_and_launcher_tasks_are_fine():
    def launcher(target, **kw):
        return OmegaConf.create({"_target_": f"hydra_plugins.{target}", **kw})

    joblib = launcher("hydra_joblib_launcher.JoblibLauncher")
    with pytest.raises(ValueError, match="re-execute the whole sweep.*ddp_spawn"):
        refuse_subprocess_ddp(OmegaConf.create({"strategy": "ddp", "devices": 2}), joblib)
    refuse_subprocess_ddp(OmegaConf.create({"strategy": "ddp_spawn", "devices": 2}), joblib)
    slurm = "hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    refuse_subprocess_ddp(
        OmegaConf.create({"strategy": "ddp", "devices": 4}),
        launcher(slurm, tasks_per_node=4, gpus_per_node=4),
    )
    with pytest.raises(ValueError, match="re-execute"):  # one task a node: Lightning would start the rest
        refuse_subprocess_ddp(OmegaConf.create({"strategy": "ddp", "devices": 4}), launcher(slurm))


def test_a_slurm_job_whose_tasks_or_gpus_differ_from_the_devices_is_refused_naming_both():
    slurm = OmegaConf.create(
        {"_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"}
    )
    with pytest.raises(ValueError, match="tasks_per_node=4 .* trainer.devices=2"):
        refuse_subprocess_ddp(
            OmegaConf.create({"strategy": "ddp", "devices": 2}),
            {**slurm, "tasks_per_node": 4, "gpus_per_node": 4},
        )
    with pytest.raises(ValueError, match="gpus_per_node=4 but trainer.devices=1"):
        refuse_subprocess_ddp(
            OmegaConf.create({"devices": 1, "accelerator": "gpu"}), {**slurm, "gpus_per_node": 4}
        )
    refuse_subprocess_ddp(
        OmegaConf.create({"devices": 1, "accelerator": "gpu"}), {**slurm, "gpus_per_node": 1}
    )


def test_cells_of_two_versions_of_the_data_are_reported_once():
    from types import SimpleNamespace

    from mtlpose.sweep.launch_hooks import _data_changed

    def cell(h):
        return SimpleNamespace(data=SimpleNamespace(tags={"data_hash": h} if h else {}))

    assert _data_changed([cell("a"), cell("a"), cell(None)]) == ""
    note = _data_changed([cell("a"), cell("b"), cell("a")])
    assert note.startswith("the dataset changed during the sweep") and "2 on a, 1 on b" in note


def test_a_stopped_sweep_prints_each_killed_cell_once(tmp_path, capsys):
    """A job that wrote its KILLED line while its run stayed RUNNING: the stop records the run KILLED
    without printing its line again; a cell whose job said nothing gets its line."""
    import io
    import json
    import time

    from mtlpose import runs
    from mtlpose.record.store import client_for, experiment_id
    from mtlpose.sweep import console
    from mtlpose.sweep.launch_hooks import SweepCallback
    from tests.helpers.stores import empty_store

    uri = empty_store(tmp_path / "mlflow.db")
    client = client_for(uri)
    exp_id = experiment_id(client, "it")
    parent = client.create_run(exp_id).info.run_id
    cells = {
        name: client.create_run(exp_id, tags={runs.PARENT: parent, runs.RUN_NAME: name}).info.run_id
        for name in ("ph-ew-s0", "hb-ew-s0")
    }
    out = io.StringIO()
    cb = SweepCallback()
    cb.t0 = time.time()
    cb.parent_id, cb.progress = parent, console.Progress(tmp_path, total=2, parallel=2, out=out)
    cb.client = client  # as the launch's start opened it
    folder = tmp_path / console.CELLS_DIR
    folder.mkdir(parents=True)
    status = {"job": 0, "name": "hb-ew-s0", "run_id": cells["hb-ew-s0"], "status": "KILLED", "wall_s": 8.0}
    (folder / "0.json").write_text(json.dumps(status))
    cb._close_interrupted("it")
    lines = [x for x in out.getvalue().splitlines() if x.startswith("[")]
    assert len(lines) == 2 and sum("hb-ew-s0" in x for x in lines) == 1 and "ph-ew-s0" in lines[1]
    assert "2 cells, 2 failed (0 trained, 2 killed)" in capsys.readouterr().out  # as many as lines
    assert {client.get_run(r).info.status for r in cells.values()} == {"KILLED"}
    assert client.get_run(parent).info.status == "KILLED"


@pytest.mark.parametrize("launcher", ["slurm", "ray_cluster"])
def test_the_cluster_launchers_refuse_a_store_on_this_machines_disk(launcher):
    hydra_cfg = _compose("sweep=paper", f"hydra/launcher={launcher}").hydra.launcher
    name = {"slurm": "SLURM", "ray_cluster": "Ray"}[launcher]
    for uri in ("sqlite:////shared/mlflow.db", "file:///shared/mlruns", "/shared/mlruns", "mlruns"):
        with pytest.raises(ValueError, match=f"tracking.uri={uri} .* the {name} launcher") as e:
            refuse_file_store(uri, hydra_cfg)
        assert "MLFLOW_TRACKING_URI" in str(e.value)
    for uri in ("http://head:5000", "https://mlflow.lab.org", "postgresql://u@db/mlflow"):
        refuse_file_store(uri, hydra_cfg)
    for local in ("local", "local_parallel", "submitit_local_test"):  # this machine's processes
        refuse_file_store("sqlite:////tmp/mlflow.db", _compose(f"hydra/launcher={local}").hydra.launcher)


def test_a_gpu_training_on_ray_must_ask_ray_for_its_gpus():
    cfg = _compose("sweep=paper", "hydra/launcher=ray_cluster")
    assert cfg.trainer.accelerator == "gpu" and cfg.hydra.launcher.ray.remote.num_gpus == 0
    with pytest.raises(
        ValueError, match=r"ray.remote.num_gpus=0: a Ray task that asks for no GPU sees every"
    ):
        check_gpus(cfg.trainer, cfg.hydra.launcher)
    cfg.hydra.launcher.ray.remote.num_gpus = 1
    check_gpus(cfg.trainer, cfg.hydra.launcher)
    cfg.trainer.devices = 2
    with pytest.raises(ValueError, match=r"num_gpus=1 but trainer.devices=2"):
        check_gpus(cfg.trainer, cfg.hydra.launcher)
    cpu = _compose("sweep=quick", "hydra/launcher=ray_cluster")  # CPU cells ask for no GPU
    check_gpus(cpu.trainer, cpu.hydra.launcher)
