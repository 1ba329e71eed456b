"""Fixtures every test folder shares: the generated toy dataset (one a session) and the real config
composer (the one place tests compose ``conf/``)."""

from __future__ import annotations

import os

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra

from mtlpose.data.toy import write_toy_dataset
from tests.helpers.configs import compose_config


def pytest_configure(config):
    """Each pytest-xdist worker gets its share of the cores, as the sweep's side-by-side cells do:
    torch's default (every core in every process) oversubscribes them, and its small ops then wait
    on each other's threads."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))


@pytest.fixture(scope="session")
def toy_root(tmp_path_factory):
    """A small generated dataset (16 / 8 / 8 images, 128 px, with masks and label extras)."""
    return write_toy_dataset(tmp_path_factory.mktemp("toy") / "ds")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A real MLflow tracking store (sqlite) shared by a test module; migrations run once."""
    from mtlpose.record.store import client_for
    from tests.helpers.stores import empty_store

    uri = empty_store(tmp_path_factory.mktemp("mlflow") / "mlflow.db")
    return uri, client_for(uri)


@pytest.fixture(scope="session")
def speedplus_root(tmp_path_factory):
    """A SPEED+-layout copy of 40 of our renders (192 x 120, SPEED+'s lens, grayscale JPEG), see
    :mod:`tests.helpers.speedplus`; the keypoints stay out of the folder, as in SPEED+
    (:func:`speedplus_keypoints`)."""
    from mtlpose.render.dataset import render_dataset
    from tests.helpers.render import small_settings
    from tests.helpers.speedplus import write_speedplus_copy

    src = tmp_path_factory.mktemp("renders")
    render_dataset(
        small_settings(src, num_images=40, render_resolution=(192, 120), write_resolution=(192, 120))
    )
    root = write_speedplus_copy(src, tmp_path_factory.mktemp("speedplus") / "speedplus")
    (root.parent / "keypoints.json").write_text((src / "keypoints.json").read_text())
    return root


@pytest.fixture
def make_cfg():
    """``make_cfg(overrides)`` -> the composed ``train`` config, as ``mtlpose-train`` would see it."""
    yield lambda overrides: compose_config("train", overrides)
    GlobalHydra.instance().clear()


# The modules whose tests take minutes (real launches against real services): the suite starts them
# first, so that two processes end together instead of one running a long test alone at the end
# (measured: 22 min in collection order, 2 cores). Keyed by module path, dealt round-robin: the
# first, third, ... to the first process. The modules of the SLURM cluster, the Ray head and the
# shared server (session fixtures: one set a process) share the first process, and the two shares
# take about as long.
LONG_FIRST = (
    "tests/sweep/test_docs_clusters.py",
    "tests/sweep/test_interrupt.py",
    "tests/sweep/test_slurm.py",
    "tests/sweep/test_sweep.py",
    "tests/sweep/test_ray.py",
    "tests/sweep/test_server.py",
    "tests/sweep/test_shared_server.py",
    "tests/sweep/test_reuse.py",
    "tests/training/test_ranks_equal.py",
    "tests/sweep/test_paper.py",
    "tests/sweep/test_front.py",
)


def _run_long_first(items) -> None:
    """Reorder in place so that each of pytest-xdist's processes starts with its share of the
    :data:`LONG_FIRST` modules (dealt round-robin, in that order), then its share of the rest:
    ``worksteal`` hands each process an equal contiguous run of the list first. A module's tests stay
    together and in order (its module fixtures are set up once)."""
    import os

    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    modules: dict[str, list] = {}
    for item in items:
        modules.setdefault(item.nodeid.split("::", 1)[0], []).append(item)
    long = [modules.pop(m) for m in LONG_FIRST if m in modules]
    rest = [t for tests in modules.values() for t in tests]
    share = -(-len(items) // workers)  # each process's first run of the list
    runs: list[list] = [[] for _ in range(workers)]
    for i, tests in enumerate(long):
        runs[i % workers] += tests
    for r in runs:  # filled up to its share with the other tests, in collection order
        while rest and len(r) < share:
            r.append(rest.pop(0))
    items[:] = [t for r in runs for t in r] + rest


def pytest_collection_modifyitems(config, items):
    """Long modules first (:func:`_run_long_first`); the GPU tier (``-m gpu``) is skipped, with the
    reason, where torch sees no CUDA device."""
    _run_long_first(items)
    gpu = [item for item in items if item.get_closest_marker("gpu")]
    if not gpu:
        return
    import torch

    if torch.cuda.is_available():
        return
    why = "no CUDA device (torch.cuda.is_available() is False): the GPU tier needs one"
    for item in gpu:
        item.add_marker(pytest.mark.skip(reason=why))
