"""End to end: mtlpose-train's train(cfg) on a generated dataset, tracked in a sqlite MLflow store."""

import csv
import json

import lightning as L
import mlflow
import pytest
import torch
from omegaconf import OmegaConf

from mtlpose.data.format import read_split
from mtlpose.model.layers import MapHead
from mtlpose.model.network import count_params as n_params
from mtlpose.tasks.pose import PoseHead
from mtlpose.training.guards import TaskSetError
from mtlpose.training.prior import prior_metrics
from mtlpose.training.train import build, load_run, train
from tests.helpers.overrides import TINY_MODEL
from tests.helpers.overrides import train_overrides as overrides

TINY = TINY_MODEL


@pytest.mark.slow
def test_train_end_to_end_keeps_the_weights_once(toy_root, tmp_path, make_cfg):
    out, db = tmp_path / "run", tmp_path / "mlflow.db"
    metrics = train(make_cfg(overrides(toy_root, out, db, "tasks=phbs", "eval_untrained=true")))
    for code in ("P", "H"):
        for key in (
            "speed_median",
            "speed_iqr",
            "speed_mean",
            "rot_deg_median",
            "trans_m_median",
            "failures",
        ):
            assert f"test/{code}/{key}" in metrics
    assert "test/B/iou_median" in metrics and "test/S/iou_median" in metrics
    run_id = (out / "mlflow_run_id.txt").read_text()
    client = mlflow.MlflowClient(f"sqlite:///{db}")
    run = client.get_run(run_id)
    assert run.info.run_name == "phbs-ew-s0"
    width = 16  # TINY's neck: the counts are those of heads built independently at that width
    assert run.data.params["n_params/P"] == str(n_params(PoseHead(width, 9, 3, 1)))
    assert run.data.params["n_params/H"] == str(n_params(MapHead(width, 18)))
    assert run.data.tags["tasks"] == "phbs" and run.data.tags["weighting"] == "ew"
    for key in (
        "val/P/speed_median",
        "val/H/speed_median",
        "train/loss_P",
        "weight/H",
        "untrained/H/speed_median",
        "prior/speed_median",
    ):
        assert key in run.data.metrics, key
    # the label prior is computed from the labels alone: recompute it from the dataset files
    prior = prior_metrics(read_split(toy_root, "train"), read_split(toy_root, "test"))
    assert run.data.metrics["prior/rot_deg_median"] == pytest.approx(prior["rot_deg_median"])
    arts = {a.path for a in client.list_artifacts(run_id, "eval")}
    assert {"eval/test_per_image.csv", "eval/metrics.json"} <= arts
    assert client.list_artifacts(run_id, "config")[0].path == "config/config.yaml"
    rows = list(csv.DictReader((out / "test_per_image.csv").open()))
    assert len(rows) == 8 and rows[0]["filename"].endswith(".png") and "H/speed" in rows[0]
    assert json.loads((out / "metrics.json").read_text()) == pytest.approx(metrics)

    # a FINISHED run keeps its weights once, as the run's artifact, and no checkpoint
    assert not list(out.rglob("*.ckpt")) and not (out / "checkpoints").exists()
    assert [a.path for a in client.list_artifacts(run_id, "model")] == ["model/weights.pt"]
    saved = torch.load(
        client.download_artifacts(run_id, "model/weights.pt", str(tmp_path)), weights_only=False
    )
    assert not any("optimizer" in k for k in saved) and set(saved) == {"state_dict"}
    # ... from which it rebuilds with its saved config and scores what the run scored
    cfg = make_cfg(overrides(toy_root, out, db, "tasks=phbs"))
    (out / ".hydra").mkdir()
    OmegaConf.save(cfg, out / ".hydra" / "config.yaml")
    module, dm = load_run(out)
    again = L.Trainer(logger=False, enable_progress_bar=False, enable_model_summary=False)
    again.test(module, datamodule=dm, verbose=False)
    for key in ("test/H/speed_median", "test/P/speed_median", "test/S/iou_median"):
        assert float(again.callback_metrics[key]) == pytest.approx(metrics[key], rel=1e-4), key


CRASH = ["+callbacks.crash._target_=tests.helpers.callbacks.CrashAtEpoch", "+callbacks.crash.epoch=1"]


@pytest.mark.slow
def test_a_stopped_run_resumes_into_the_same_run(toy_root, tmp_path, make_cfg):
    """Stopped in epoch 1 of 2: the folder keeps its resume point (one checkpoint file, last.ckpt a
    link to it); restarted in the same folder it resumes into the same MLflow run, then drops it."""
    out, db = tmp_path / "run", tmp_path / "mlflow.db"
    with pytest.raises(RuntimeError, match="stopped at epoch 1"):
        train(make_cfg(overrides(toy_root, out, db, "trainer.max_epochs=2", *CRASH)))
    ckpts = out / "checkpoints"
    assert (ckpts / "last.ckpt").is_symlink() and len([p for p in ckpts.iterdir() if not p.is_symlink()]) == 1
    run_id = (out / "mlflow_run_id.txt").read_text()
    train(make_cfg(overrides(toy_root, out, db, "trainer.max_epochs=2")))
    assert (out / "mlflow_run_id.txt").read_text() == run_id
    epochs = [r["epoch"] for r in csv.DictReader((out / "epochs.csv").open())]
    assert epochs == ["0", "1"]
    client = mlflow.MlflowClient(f"sqlite:///{db}")
    steps = [m.step for m in client.get_metric_history(run_id, "train/loss_P")]
    assert steps == sorted(steps) and len(steps) == 4
    assert client.get_run(run_id).info.status == "FINISHED" and not ckpts.exists()


class Payload:
    """An object whose unpickling runs code: what a weights file must never make a load do."""

    ran = False

    def __reduce__(self):
        return (setattr, (Payload, "ran", True))


@pytest.mark.slow
def test_a_checkpoint_carrying_a_pickled_payload_is_refused_and_runs_nothing(toy_root, tmp_path, make_cfg):
    """Stopped in epoch 1 of 2, its resume point then given a payload: the resume refuses it with a
    clear error, as does load_run on a run folder whose weights carry one; nothing ran."""
    import torch

    from mtlpose.training.train import UnsafeCheckpointError

    out, db = tmp_path / "run", tmp_path / "mlflow.db"
    with pytest.raises(RuntimeError, match="stopped at epoch 1"):
        train(make_cfg(overrides(toy_root, out, db, "trainer.max_epochs=2", *CRASH)))
    last = (out / "checkpoints" / "last.ckpt").resolve()
    ckpt = torch.load(last, weights_only=True)
    torch.save({**ckpt, "extra": Payload()}, last)
    cfg = make_cfg(overrides(toy_root, out, db, "trainer.max_epochs=2"))
    with pytest.raises(UnsafeCheckpointError, match="last.ckpt holds objects other than tensors"):
        train(cfg)
    (out / ".hydra").mkdir()
    OmegaConf.save(cfg, out / ".hydra" / "config.yaml")  # what a run's folder holds
    (out / "model").mkdir()
    torch.save({"state_dict": ckpt["state_dict"], "extra": Payload()}, out / "model" / "weights.pt")
    with pytest.raises(UnsafeCheckpointError, match="weights.pt holds objects other than tensors"):
        load_run(out)
    assert not Payload.ran


def test_error_empty_task_set(toy_root, tmp_path, make_cfg):
    cfg = make_cfg(overrides(toy_root, tmp_path / "o", tmp_path / "m.db", "~tasks"))
    with pytest.raises(TaskSetError, match="no task selected.*phbs"):
        train(cfg)
    client = mlflow.MlflowClient(f"sqlite:///{tmp_path / 'm.db'}")
    assert [e.name for e in client.search_experiments()] == ["Default"]  # failed before any tracking


def test_error_segmentation_without_masks(tmp_path, make_cfg):
    from mtlpose.data.toy import write_toy_dataset

    root = write_toy_dataset(tmp_path / "nomask", {"train": 2, "validation": 2, "test": 2}, masks=False)
    cfg = make_cfg(overrides(root, tmp_path / "o", tmp_path / "m.db", "tasks=phs"))
    with pytest.raises(TaskSetError, match=r"S needs mask.*supports: h hb p pb ph phb \(all"):
        train(cfg)


@pytest.mark.slow
def test_resume_into_another_store_records_params_and_prior_again(toy_root, tmp_path, make_cfg):
    """The run-id file names a run of another store: the checkpoint resumes into a new run, which
    gets the parameters and reference scores the resumed fit would otherwise skip."""
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="stopped at epoch 1"):
        train(make_cfg(overrides(toy_root, out, tmp_path / "a.db", "trainer.max_epochs=2", *CRASH)))
    train(make_cfg(overrides(toy_root, out, tmp_path / "b.db", "trainer.max_epochs=2")))
    client = mlflow.MlflowClient(f"sqlite:///{tmp_path / 'b.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name("mtlpose").experiment_id])
    assert run.data.params["tasks"] == "PH" and "n_params/backbone" in run.data.params
    assert "prior/speed_median" in run.data.metrics and "test/H/speed_median" in run.data.metrics
    epochs = [r["epoch"] for r in csv.DictReader((out / "epochs.csv").open())]
    assert epochs == ["0", "1"]  # resumed: epoch 0 was not trained again


def test_the_optimiser_is_fused_adamw_with_the_per_tensor_update(toy_root, tmp_path, make_cfg):
    """The profiles' AdamW runs fused (one kernel over all tensors, the cheaper CPU step); the update
    is AdamW's: one step of the configured optimiser moves every weight as the per-tensor loop does."""
    from mtlpose.training.train import build

    cfg = make_cfg(overrides(toy_root, tmp_path / "o", tmp_path / "m.db", "tasks=ph"))
    module, _ = build(cfg)
    (opt,), _ = module.configure_optimizers()
    assert isinstance(opt, torch.optim.AdamW) and opt.defaults["fused"]
    params = [p for g in opt.param_groups for p in g["params"]]
    hyper = ("lr", "betas", "eps", "weight_decay", "amsgrad")
    ref = torch.optim.AdamW(
        [
            {"params": [p.detach().clone().requires_grad_() for p in g["params"]], **{k: g[k] for k in hyper}}
            for g in opt.param_groups
        ],
        foreach=False,
        fused=False,
    )
    assert not ref.defaults["fused"] and not ref.param_groups[0]["fused"]
    copies = [p for g in ref.param_groups for p in g["params"]]
    torch.manual_seed(0)
    for p, q in zip(params, copies, strict=True):
        p.grad = torch.randn_like(p)  # the parameter's strides (NHWC convs), as autograd writes them
        q.grad = p.grad.clone()
    opt.step()
    ref.step()
    moved = max((p - q).abs().max().item() for p, q in zip(params, copies, strict=True))
    assert moved < 1e-6


def test_a_stopped_run_is_left_to_whoever_opened_it(toy_root, tmp_path, make_cfg):
    """Lightning finalizes its logger "failed" on an interrupt, before the interrupt reaches train()'s
    caller. A run the caller opened (a sweep job, which then records KILLED) stays RUNNING for the
    caller's record, so a job killed in between cannot leave an interrupted cell FAILED; a run train()
    opened itself ends FAILED, as Lightning marks it."""
    from mtlpose.record import store

    stop = "+callbacks.stop._target_=tests.helpers.callbacks.StopAtFirstStep"
    db = tmp_path / "m.db"
    cfg = make_cfg(overrides(toy_root, tmp_path / "a", db, "tasks=h", stop))
    client = store.client_for(cfg.tracking.uri)
    exp_id = store.experiment_id(client, cfg.tracking.experiment_name)
    owned = client.create_run(exp_id).info.run_id
    with pytest.raises(SystemExit):  # Lightning's answer to KeyboardInterrupt
        train(cfg, owned)
    assert client.get_run(owned).info.status == "RUNNING"
    with pytest.raises(SystemExit):
        train(make_cfg(overrides(toy_root, tmp_path / "b", db, "tasks=h", stop)))
    (own,) = [r for r in client.search_runs([exp_id]) if r.info.run_id != owned]
    assert own.info.status == "FAILED"


def test_the_logger_writes_through_the_client_it_is_handed(toy_root, tmp_path, make_cfg, monkeypatch):
    """A job hands train() its MLflow client; Lightning's logger writes through that one, not a
    client of its own."""
    from mtlpose.record import store

    stop = "+callbacks.stop._target_=tests.helpers.callbacks.StopAtFirstStep"
    cfg = make_cfg(overrides(toy_root, tmp_path / "a", tmp_path / "m.db", "tasks=h", stop))
    client = store.client_for(cfg.tracking.uri)
    run_id = client.create_run(store.experiment_id(client, cfg.tracking.experiment_name)).info.run_id
    writes = []
    log_batch = client.log_batch
    monkeypatch.setattr(client, "log_batch", lambda *a, **kw: writes.append(kw) or log_batch(*a, **kw))
    with pytest.raises(SystemExit):
        train(cfg, run_id, client)
    assert any(w.get("params") for w in writes) and client.get_run(run_id).data.params


@pytest.mark.slow
def test_a_failing_figure_costs_neither_the_weights_nor_the_run(
    toy_root, tmp_path, make_cfg, monkeypatch, caplog
):
    """The figure comes after the weights, and its failure is a warning in the run's log."""
    import mtlpose.training.callbacks as callbacks

    def broken(*args, **kwargs):
        raise RuntimeError("can't convert cuda:0 device type tensor to numpy")

    monkeypatch.setattr(callbacks, "prediction_figure", broken)
    out, db = tmp_path / "run", tmp_path / "mlflow.db"
    cfg = make_cfg(overrides(toy_root, out, db, "tasks=p"))
    with caplog.at_level("WARNING", logger="mtlpose.training.callbacks"):
        train(cfg)
    assert "the qualitative figure failed (RuntimeError: can't convert cuda:0" in caplog.text
    client = mlflow.MlflowClient(f"sqlite:///{db}")
    run_id = (out / "mlflow_run_id.txt").read_text()
    assert client.get_run(run_id).info.status == "FINISHED"
    assert [a.path for a in client.list_artifacts(run_id, "model")] == ["model/weights.pt"]
    assert client.list_artifacts(run_id, "figures") == []
    saved = client.download_artifacts(run_id, "model/weights.pt", str(tmp_path))
    build(cfg)[0].load_state_dict(torch.load(saved, weights_only=True)["state_dict"])  # the whole network


@pytest.mark.parametrize(
    ("trainer", "world"),
    [
        ({"devices": 1}, 1),
        ({"devices": 4, "num_nodes": 2}, 8),
        ({"devices": [0, 2]}, 2),
        ({"devices": "0,1,3"}, 3),
        ({"devices": "auto", "accelerator": "cpu"}, 1),
        ({"devices": -1, "accelerator": "cpu"}, 1),
    ],
)
def test_value_world_size_of_a_trainer_config(trainer, world):
    from mtlpose.training.train import world_size_of

    assert world_size_of(trainer) == world


def test_value_the_global_batch_divides_among_the_ranks():
    from mtlpose.training.train import per_rank_batch

    assert per_rank_batch(16, 1) == 16 and per_rank_batch(16, 4) == 4
    with pytest.raises(ValueError, match=r"data.batch_size=16 is the global batch .* 3 training processes"):
        per_rank_batch(16, 3)
