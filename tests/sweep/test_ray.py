"""The Ray launcher: a tiny grid on a local Ray instance this module starts; a head that does not answer."""

import secrets
import socket
import time

import pandas as pd
import pytest
from omegaconf import OmegaConf

from mtlpose.data.toy import write_toy_dataset
from mtlpose.record.store import client_for
from mtlpose.sweep import ray_check
from tests.helpers.sweeps import launch, sweep_runs


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return write_toy_dataset(tmp_path_factory.mktemp("raydata"), masks=False)  # S fails on it


@pytest.mark.integration
@pytest.mark.slow
def test_a_grid_runs_on_a_ray_cluster_with_the_shared_servers_credentials(
    ray_head, shared_server, toy, tmp_path, monkeypatch
):
    """A three-cell grid through ``hydra/launcher=ray_cluster`` on a running head, logging to the
    basic-auth server of docs/clusters.md: the node was started without any ``MLFLOW_`` variable, so
    the workers write (and H's and PH's cells FINISH) only with the credentials the launch hands them
    from its own environment; the password is in no file of the sweep folder (multirun.yaml, each
    job's .hydra/) and not on its console. HS fails on its worker (the dataset has no masks): the
    launch reports it and exits 1."""
    address, token = ray_head
    monkeypatch.setenv("RAY_AUTH_TOKEN", token)
    for k, v in shared_server.env().items():  # the sweep's side (and this process reading back)
        monkeypatch.setenv(k, v)
    sweep = tmp_path / "s"
    log = launch(
        sweep,
        shared_server.uri,
        "tasks=h,ph,hs",
        "weighting=ew",
        f"data.root={toy}",
        "hydra/launcher=ray_cluster",
        f"hydra.launcher.ray.init.address={address}",
        rc=1,
    )
    assert "Connected to Ray cluster" in log
    assert "3 cells, 1 failed (2 trained, 1 failed)" in log and "1 FAILED cell: exit status 1" in log, log[
        -3000:
    ]
    parent, kids = sweep_runs(client_for(shared_server.uri), "s")
    assert parent.info.status == "FINISHED" and sorted(kids) == ["h-ew", "hs-ew", "ph-ew"]
    assert kids.pop("hs-ew").info.status == "FAILED"
    for name, r in kids.items():
        assert r.info.status == "FINISHED", (name, r.data.tags.get("error"))
        assert "test/H/speed_median" in r.data.metrics and "test/H/speed_iqr" in r.data.metrics
    assert "test/P/speed_median" in kids["ph-ew"].data.metrics
    report = sweep / "report"
    cells = pd.read_csv(report / "cells.csv")
    assert sorted(cells.tasks + "-" + cells.weighting) == ["h-ew", "hs-ew", "ph-ew"]
    h = kids["h-ew"].data.metrics["test/H/speed_median"]
    assert f"{h:.3f}" in (report / "report.md").read_text()
    files = [p for p in sweep.rglob("*") if p.is_file()]
    saved = {p.relative_to(sweep).as_posix() for p in files}
    assert "multirun.yaml" in saved and len([p for p in saved if p.endswith(".hydra/config.yaml")]) == 3
    secret = shared_server.password.encode()
    assert not [p for p in files if secret in p.read_bytes()], "the password was written to the sweep"
    assert shared_server.password not in log


@pytest.mark.integration
@pytest.mark.slow
def test_a_ray_head_that_does_not_answer_fails_in_seconds(shared_server, tmp_path, monkeypatch):
    """ray.init would retry for minutes; the sweep stops before its parent run, naming the setting."""
    for k, v in shared_server.env().items():
        monkeypatch.setenv(k, v)
    monkeypatch.setenv("RAY_AUTH_TOKEN", secrets.token_hex(32))  # past the token check: to the address
    with socket.socket() as closed:  # bound, never listening: refused, and no one else gets the port
        closed.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{closed.getsockname()[1]}"
        t0 = time.time()
        with pytest.raises(AssertionError) as failed:
            launch(
                tmp_path / "s",
                shared_server.uri,
                "tasks=h,ph",
                "weighting=ew",
                f"data.root={tmp_path}",  # never read: the check comes first
                "tracking.experiment_name=ray-unanswered",
                "hydra/launcher=ray_cluster",
                f"hydra.launcher.ray.init.address={address}",
            )
        wall = time.time() - t0
    err = str(failed.value)
    assert f"{ray_check.SETTING}={address}: no Ray cluster answers" in err
    assert "Traceback" not in err and err.count("no Ray cluster answers") == 1
    assert wall < 30, wall
    client = client_for(shared_server.uri)
    exp = client.get_experiment_by_name("ray-unanswered")
    assert exp is None or not client.search_runs([exp.experiment_id])


def _launcher(address, temp_dir, target=ray_check.RAY_LAUNCHER):
    return OmegaConf.create(
        {"_target_": target, "ray": {"init": {"address": address, "_temp_dir": temp_dir}}}
    )


def test_which_ray_addresses_are_checked(tmp_path, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with socket.socket() as closed:
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]
        # other launchers, and a local Ray that ray.init is to start (no cluster recorded), pass
        ray_check.check_ray_address(_launcher(f"127.0.0.1:{port}", None, target="hydra.BasicLauncher"))
        ray_check.check_ray_address(_launcher(None, str(tmp_path)))
        for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}"):
            with pytest.raises(ray_check.RayUnreachable, match=f"init.address={address}: no Ray cluster"):
                ray_check.check_ray_address(_launcher(address, str(tmp_path)))
        # null and auto join what RAY_ADDRESS names, as ray.init does
        monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")
        for address in (None, "auto"):
            with pytest.raises(ray_check.RayUnreachable, match=f"init.address={address}: no Ray"):
                ray_check.check_ray_address(_launcher(address, str(tmp_path)))
