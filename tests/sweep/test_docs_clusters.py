"""docs/clusters.md is commands that run: every command of its ``bash`` blocks, in order, shrunk to
this machine by the substitutions :mod:`tests.helpers.docs` lists, against a real single-node SLURM
with accounting, a PostgreSQL-backed ``mlflow server`` with basic authentication, and a local Ray
head: the dataset rendered by SLURM jobs, the backbone staged to a file, the server, then every
launch line, each training its cell on that dataset from that file."""

import getpass
import re
import time

import pytest

from mtlpose.record import tracking
from mtlpose.record.store import client_for, experiment_id
from tests.helpers import docs, slurm, tracking_server
from tests.helpers.postgres import Postgres, missing
from tests.helpers.sweeps import PAPER_SHRUNK

DATA = "$SHARED/data/paper"
WEIGHTS = "$SHARED/weights/efficientnet_b0.pth"
SECTIONS = ("Data and weights on shared storage", "A shared tracking server", "Launching")
# the test cluster's slots for a SLURM job of the docs (one CPU, little memory, short limits)
SLURM_SLOTS = {
    "hydra.launcher.partition": slurm.PARTITION,
    "hydra.launcher.gpus_per_node": "0",
    "hydra.launcher.cpus_per_task": "1",
    "hydra.launcher.mem_gb": "1",
    "hydra.launcher.timeout_min": "5",
    "hydra.launcher.signal_delay_s": "5",
}
RENDER_SIZE = ["num_images=24", "resolution.render=128", "resolution.write=64", "spp=4"]


def test_every_command_of_the_docs_is_one_the_suite_runs():
    """The quick tier's guard: a command added to docs/clusters.md that the integration test below
    would not know how to run, or outside the sections it runs, fails here."""
    every = docs.commands()
    assert every and [c for c in every if docs.kind(c) is None] == []
    assert [c for s in SECTIONS for c in docs.commands(s)] == every
    trains = [c for c in every if docs.kind(c) in ("mtlpose-train", "sbatch")]
    assert len(trains) >= 6
    for c in trains:  # every launch trains on the rendered data, from the staged weights
        assert f"data.root={DATA}" in c and f"model.backbone.pretrained={WEIGHTS}" in c, c
    (render,) = [c for c in every if docs.kind(c) == "mtlpose-render"]
    assert f"out_dir={DATA}" in render and "hydra/launcher=slurm" in render
    (stage,) = [c for c in every if docs.kind(c) == "python"]
    assert WEIGHTS in stage


def _launch_shrink(i: int, command: str, shared, ray_address: str) -> docs.Shrink:
    on_slurm = "hydra/launcher=slurm" in command
    return docs.Shrink(
        text={"HEAD_HOST:6379": ray_address},
        values={
            **(SLURM_SLOTS if on_slurm else {}),
            "hydra.launcher.tasks_per_node": "2",  # four GPUs a cell: two gloo ranks
            "trainer.devices": "2",
            "hydra.launcher.n_jobs": "2",
            "hydra.launcher.ray.remote.num_gpus": "0",
            "hydra.sweep.dir": f"{shared}/sweeps/{i}",
            "--partition": slurm.PARTITION,
            "--mem": "1G",
        },
        added={
            "mtlpose-train": [
                *(o for o in PAPER_SHRUNK if not o.startswith("trainer.max_epochs=")),
                "trainer.max_epochs=1",
                "tasks=ph",
                "weighting=ew",
                "hydra.sweeper.extra=[]",
                "tracking.log_model=false",
                f"tracking.experiment_name=docs-{i}",
                f"hydra.sweep.dir={shared}/sweeps/{i}",
                *(f"{k}={v}" for k, v in SLURM_SLOTS.items() if on_slurm),
            ]
        },
    )


def _wait_for_job(cluster, job: str, timeout_s: float = 600) -> str:
    """Until SLURM lists the job no more; its state in SLURM's accounting."""
    deadline = time.time() + timeout_s
    while cluster.run("squeue", "-h", "-j", job, check=False).strip():
        assert time.time() < deadline, f"SLURM job {job} still running after {timeout_s} s"
        time.sleep(1)
    out = cluster.run("sacct", "-n", "-X", "-P", "-o", "State", "-j", job)
    return out.split()[0] if out.split() else "?"


@pytest.mark.integration
@pytest.mark.slow
def test_the_docs_commands_run_in_order_shrunk(cluster, ray_head, tmp_path, monkeypatch):
    why = missing()
    if why:
        pytest.skip(why)
    address, token = ray_head
    shared = tmp_path / "shared"
    env = {k: v for k, v in cluster.env.items() if not k.startswith(("MLFLOW_", "MTLPOSE_", "PG"))}
    session = docs.Session({**env, "RAY_AUTH_TOKEN": token}, tmp_path)

    # the data: rendered by two SLURM jobs (shards) into the shared folder; the weights staged
    data = docs.Shrink(
        text={
            "export SHARED=/shared/mtlpose": f"export SHARED={shared}",
            "'efficientnet_b0', pretrained=True": "'test_efficientnet', pretrained=False",
        },
        values={**SLURM_SLOTS, "shard": "0,1", "num_shards": "2"},
        added={"mtlpose-render": RENDER_SIZE},
    )
    for command in map(data, docs.commands(SECTIONS[0])):
        session.run(command)
    splits = {p.name for p in (shared / "data" / "paper").glob("*.json")}
    assert {"train.json", "validation.json", "test.json"} <= splits, splits
    assert (shared / "weights" / "efficientnet_b0.pth").is_file()
    assert set(_render_states(cluster, shared)) == {"COMPLETED"}

    # the server, by its section's commands (tests/helpers/tracking_server.py)
    with Postgres() as pg:
        server, proc = tracking_server.serve(shared, pg)
        try:
            session.env.update(server.env())
            for k, v in server.env().items():  # this process reads the runs back as the same user
                monkeypatch.setenv(k, v)
            # the launches side by side (each its own sweep folder and experiment), as several users
            # of one cluster would start them: most of a launch's time is waiting for its jobs. Each
            # starts once the one before has passed its checks (2 cores: six at once starve the server)
            started = []
            for i, command in enumerate(docs.commands(SECTIONS[2])):
                command = _launch_shrink(i, command, shared, address)(command)
                log = tmp_path / f"launch-{i}.log"
                started.append((i, command, log, session.start(command, log), time.time()))
                _wait_for_header(started[-1][3], log, sbatch=command.startswith("sbatch"))
            for i, command, log, launch, t0 in started:
                rc = launch.wait(timeout=900)
                assert rc == 0, f"`{command}` exited {rc}:\n{log.read_text()[-4000:]}"
                _check_launch(session, cluster, server, command, log.read_text(), i)
                print(f"docs launch {i} ({' '.join(command.split()[:3])}): {time.time() - t0:.0f} s")
        finally:
            _stop_launches(session, cluster)
            tracking_server.stop(proc)


def _stop_launches(session, cluster) -> None:
    """After a failure: no launch or SLURM job of this test goes on (the cluster serves the session's
    other tests): each launch's process group SIGINT (a stop), SIGKILL after 30 s; every job cancelled."""
    import os
    import signal

    for proc in session.background:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
    for proc in session.background:
        try:
            proc.wait(timeout=30)
        except Exception:  # noqa: BLE001 - it did not stop: killed
            os.killpg(proc.pid, signal.SIGKILL)
    cluster.run("scancel", "--user", getpass.getuser(), check=False)


def _wait_for_header(proc, log, sbatch: bool, timeout_s: float = 180) -> None:
    """Until a launch prints its header (its checks passed, its jobs started), ends, or (sbatch)
    submits its job."""
    deadline = time.time() + timeout_s
    mark = "Submitted batch job" if sbatch else " at a time"
    while proc.poll() is None and mark not in log.read_text() and time.time() < deadline:
        time.sleep(0.5)


def _render_states(cluster, shared) -> list[str]:
    folders = (shared / "render" / ".submitit").iterdir()
    jobs = sorted({p.name.split("_")[0] for p in folders if p.name[0].isdigit()})
    assert jobs, "no SLURM job rendered the dataset"
    states = []
    for job in jobs:
        out = cluster.run("sacct", "-n", "-X", "-P", "-o", "State", "-j", job)
        states += out.split()
    return states


def _check_launch(session, cluster, server, command: str, log: str, i: int) -> None:
    """One launch line, ended with 0: under sbatch its job COMPLETED, its log the launch's console;
    its one cell FINISHED in MLflow, trained on the rendered data from the staged weights."""
    if command.startswith("sbatch"):
        job = re.search(r"Submitted batch job (\d+)", log).group(1)
        state = _wait_for_job(cluster, job)
        log = next(session.cwd.glob(f"shared/grid-{job}.log")).read_text()
        assert state == "COMPLETED", log[-3000:]
    assert "1 cells, 0 failed (1 trained)" in log, f"{command}\n{log[-3000:]}"
    client = client_for(server.uri)
    exp_id = experiment_id(client, f"docs-{i}")
    parent = tracking.latest_parent(client, exp_id)
    (cell,) = tracking.children(client, exp_id, parent)
    assert len(client.search_runs([exp_id])) == 2, command  # the parent and the cell: no rank's own run
    assert cell.info.status == "FINISHED", (command, cell.data.tags.get("error"))
    params = cell.data.params
    shared = session.env["SHARED"]
    assert params["backbone_weights"] == f"{shared}/weights/efficientnet_b0.pth", command
    assert params["data/images"].startswith("24 at"), (command, params["data/images"])
    if "trainer.devices=2" in command:
        assert params["world_size"] == "2", command
