"""The GPU tier (``pytest -m gpu``): what needs CUDA, skipped with the reason without it.

A shrunk paper cell on the GPU in bf16, a ``cuda_ad_rgb`` render against the LLVM variant's labels,
and the paper step benchmark's images per second (printed, and written to ``$GPU_TIER_OUT`` when
set, for docs/measurements.md).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mtlpose.data.format import SPLITS, read_split
from tests.helpers.overrides import TINY_MODEL
from tests.helpers.stores import empty_store

pytestmark = [pytest.mark.gpu, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]


def _out(name: str, value: dict) -> None:
    print(name, json.dumps(value))
    if os.environ.get("GPU_TIER_OUT"):
        folder = Path(os.environ["GPU_TIER_OUT"])
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{name}.json").write_text(json.dumps(value, indent=1))


def test_a_shrunk_paper_cell_trains_on_cuda_in_bf16(toy_root, tmp_path, make_cfg):
    import mlflow
    import torch

    from mtlpose.training.train import train

    out, db = tmp_path / "run", tmp_path / "mlflow.db"
    cfg = make_cfg(
        [
            "experiment=paper",  # trainer=gpu: bf16-mixed, fused AdamW, clipping, cudnn benchmark
            "tasks=ph",
            "weighting=ew",
            f"data.root={toy_root}",
            f"paths.output_dir={out}",
            f"tracking.uri={empty_store(db)}",
            "tracking.log_model=false",  # the weights stay in the run folder
            *TINY_MODEL,
            "trainer.max_epochs=2",
            "trainer.limit_train_batches=2",
            "data.batch_size=4",
            "data.num_workers=2",
        ]
    )
    assert cfg.trainer.precision == "bf16-mixed" and cfg.trainer.accelerator == "gpu"
    metrics = train(cfg)
    assert np.isfinite(metrics["test/P/speed_median"]) and np.isfinite(metrics["test/H/speed_median"])
    run = mlflow.MlflowClient(f"sqlite:///{db}").get_run((out / "mlflow_run_id.txt").read_text())
    assert run.info.status == "FINISHED" and run.data.params["precision"] == "bf16-mixed"
    state = torch.load(out / "model" / "weights.pt", map_location="cpu", weights_only=True)["state_dict"]
    assert all(v.device.type == "cpu" for v in state.values() if torch.is_tensor(v))
    assert (out / "figures" / "qualitative.png").stat().st_size > 0
    _out("paper_cell", {"device": torch.cuda.get_device_name(), **metrics})


def test_cuda_render_labels_equal_the_llvm_renders(tmp_path):
    from mtlpose.render.dataset import render_dataset
    from mtlpose.render.writer import read_png
    from tests.helpers.render import small_settings

    roots = {}
    for variant in ("llvm_ad_rgb", "cuda_ad_rgb"):
        roots[variant] = tmp_path / variant
        render_dataset(small_settings(roots[variant], num_images=8, variant=variant))
    llvm, cuda = ({r.filename: r for s in SPLITS for r in read_split(root, s)} for root in roots.values())
    assert llvm.keys() == cuda.keys() and len(llvm) == 8
    ious = []
    for name, a in llvm.items():
        b = cuda[name]
        # the pose and its projections do not depend on the variant; the mask's edge may by a pixel
        np.testing.assert_allclose(a.q_vbs2tango_true, b.q_vbs2tango_true, atol=1e-12)
        np.testing.assert_allclose(a.r_Vo2To_vbs_true, b.r_Vo2To_vbs_true, atol=1e-12)
        np.testing.assert_allclose(a.keypoints_px, b.keypoints_px, atol=1e-6)
        np.testing.assert_allclose(a.bbox_xyxy, b.bbox_xyxy, atol=1.0)
        ma, mb = (read_png(root / a.mask) > 0 for root in roots.values())
        ious.append((ma & mb).sum() / max((ma | mb).sum(), 1))
    assert min(ious) > 0.97, ious
    _out("render", {"images": len(llvm), "mask_iou_min": float(min(ious))})


def test_the_paper_step_benchmark_on_cuda(tmp_path):
    import torch

    res = tmp_path / "step.json"
    cmd = [sys.executable, str(REPO / "bench" / "train_step.py"), "--device", "cuda", "--batch", "16",
           "--amp", "--steps", "10", "--rounds", "2", "--json", str(res)]  # fmt: skip
    subprocess.run(cmd, check=True, cwd=REPO, timeout=900)
    step = json.loads(res.read_text())
    assert step["images_per_s_memory"] > 0 and step["device"] == torch.cuda.get_device_name()
    _out("paper_step", step)


def test_two_gpu_ranks_train_one_cell_with_synchronised_batch_norms(toy_root, tmp_path):
    """One cell on two GPUs (``ddp_spawn``, one process per GPU): the run says two ranks with
    synchronised batch norms (timm's converter, :func:`mtlpose.training.train.for_ranks`), and it
    finishes with its scores."""
    import mlflow
    import torch

    if torch.cuda.device_count() < 2:
        pytest.skip(f"two GPU ranks need two GPUs; this machine has {torch.cuda.device_count()}")
    db, out = tmp_path / "mlflow.db", tmp_path / "run"
    cmd = [
        str(Path(sys.executable).parent / "mtlpose-train"),
        "experiment=paper", "tasks=ph", "weighting=ew", f"data.root={toy_root}", f"paths.output_dir={out}",
        f"tracking.uri={empty_store(db)}", "tracking.log_model=false", *TINY_MODEL, "trainer.max_epochs=1",
        "trainer.limit_train_batches=2", "data.batch_size=4", "data.num_workers=0", "trainer.devices=2",
        "trainer.strategy=ddp_spawn",
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    run = mlflow.MlflowClient(f"sqlite:///{db}").get_run((out / "mlflow_run_id.txt").read_text())
    assert run.info.status == "FINISHED"
    p = run.data.params
    assert (p["world_size"], p["batch_per_rank"], p["sync_batchnorm"]) == ("2", "2", "True")
    assert np.isfinite(run.data.metrics["test/P/speed_median"])
