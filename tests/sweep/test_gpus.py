"""One GPU per parallel job: workers side by side take different slots of the visible GPUs."""

import multiprocessing as mp
import os

import pytest

from mtlpose.sweep import gpus


def _worker(folder, parallel, barrier, out):
    gpu = gpus.take_slot(folder, parallel)
    out.put((gpu, os.environ.get("CUDA_VISIBLE_DEVICES"), gpus.take_slot(folder, parallel)))
    barrier.wait()  # every worker holds its slot until all have taken one


def test_workers_side_by_side_see_one_gpu_each(tmp_path, monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "2,5,6")
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(3), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(tmp_path, 3, barrier, out)) for _ in range(3)]
    for p in procs:
        p.start()
    seen = [out.get(timeout=60) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    # each saw its own GPU alone, and kept it for its next job
    assert sorted(g for g, _, _ in seen) == ["2", "5", "6"]
    assert all(g == env == again for g, env, again in seen)


def test_nothing_to_share_or_too_many_jobs(tmp_path, monkeypatch):
    monkeypatch.setattr(gpus, "_held", {})
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0")
    assert gpus.take_slot(tmp_path, 4) is None  # one GPU: every job on it, as before
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")
    assert gpus.take_slot(tmp_path, 1) is None  # one job at a time
    with pytest.raises(ValueError, match="n_jobs=3 runs 3 jobs side by side on 2 GPUs"):
        gpus.take_slot(tmp_path, 3)
    joblib = {"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 2}
    assert gpus.slot_for_job({"accelerator": "cpu", "devices": 1}, joblib, tmp_path) is None
    assert gpus.slot_for_job({"accelerator": "gpu", "devices": 2}, joblib, tmp_path) is None  # ddp_spawn
    assert os.environ["CUDA_VISIBLE_DEVICES"] == "0,1"
