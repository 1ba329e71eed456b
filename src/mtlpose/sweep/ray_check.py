"""Under the Ray launcher: fail in seconds on a Ray head that does not answer, refuse a GPU training
whose tasks ask Ray for no GPU, and hand the workers the sweep's MLflow client settings.

``ray.init`` retries an address that does not answer for minutes; the sweep checks it before it opens
its parent run. A TCP connect to the head's GCS port is the check: it tells a wrong host or port from
a running cluster (a token or version mismatch, which ``ray.init`` reports at once, is left to it).

Ray workers get the environment of the ``ray start`` that started their node, not the sweep's:
:func:`connect` joins the cluster with the launching environment's ``MLFLOW_*`` client variables
(the server's credentials among them) in the job's ``runtime_env``, taken from ``os.environ`` at
launch, so that they are written to no file of the sweep (a yaml value would be saved in every job's
``.hydra/`` folder and in ``multirun.yaml``).
"""

from __future__ import annotations

import os
import socket

RAY_LAUNCHER = "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
SETTING = "hydra.launcher.ray.init.address"
GPUS_SETTING = "hydra.launcher.ray.remote.num_gpus"
# MLflow's variables for its server, not its client: never handed to the workers
SERVER_ONLY = ("MLFLOW_AUTH_", "MLFLOW_FLASK_", "MLFLOW_SERVER_")
# What the plugin's own ray.init would set when the config leaves it out (its CI default)
PLUGIN_OBJECT_STORE = 78643200


def is_ray(launcher_cfg) -> bool:
    return launcher_cfg.get("_target_") == RAY_LAUNCHER


class RayUnreachable(RuntimeError):
    """The Ray cluster the launcher is to join does not answer: raised before any training starts."""


def ray_head(address: str | None, temp_dir: str | None = None) -> str | None:
    """The ``host:port`` that ``ray.init(address=...)`` connects to, or None where it starts a local Ray.

    null and ``auto`` are looked up as ``ray.init`` does (``RAY_ADDRESS``, then the cluster that the last
    ``ray start`` on this machine recorded); a Ray Client address (``ray://host:port``) is its server.
    """
    if address is not None and str(address).startswith("ray://"):
        return str(address)[len("ray://") :]
    from ray._private.services import canonicalize_bootstrap_address  # what ray.init itself calls

    try:
        return canonicalize_bootstrap_address(address, temp_dir)
    except (ConnectionError, ValueError) as e:  # auto with no cluster; a malformed address
        raise RayUnreachable(f"{SETTING}={address}: {e}") from e


def check_ray_address(launcher_cfg, timeout_s: float = 5.0) -> None:
    """Raise RayUnreachable, naming the setting, when the Ray launcher's head does not accept a
    connection within ``timeout_s``. Other launchers, and a local Ray to be started, pass."""
    if not is_ray(launcher_cfg):
        return
    init = launcher_cfg.ray.init
    address = init.get("address")
    head = ray_head(address, init.get("_temp_dir"))
    if head is None:
        return
    host, _, port = head.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except (OSError, ValueError) as e:
        raise RayUnreachable(
            f"{SETTING}={address}: no Ray cluster answers at {head} ({e}). Start one "
            f"(ray start --head --port=PORT prints its address) or set {SETTING} to a running head's "
            "host:port."
        ) from e


def check_gpus(trainer_cfg, launcher_cfg) -> None:
    """Raise ValueError, naming ``hydra.launcher.ray.remote.num_gpus``, when a GPU training
    (``trainer.accelerator`` gpu or cuda: ``trainer=gpu``, ``sweep=paper``) runs under the Ray
    launcher with tasks that ask for fewer GPUs than ``trainer.devices``: a task that asks for none
    sees every GPU of its node, and every cell of the node trains on ``cuda:0``."""
    if not is_ray(launcher_cfg):
        return
    accelerator = str(trainer_cfg.get("accelerator", "auto")).lower()
    if accelerator not in ("gpu", "cuda"):
        return
    asked = (launcher_cfg.ray.get("remote") or {}).get("num_gpus") or 0
    devices = trainer_cfg.get("devices", 1)
    need = int(devices) if str(devices).isdigit() else 1
    if float(asked) <= 0:
        raise ValueError(
            f"trainer.accelerator={accelerator} under hydra/launcher=ray_cluster with "
            f"{GPUS_SETTING}={asked}: a Ray task that asks for no GPU sees every GPU of its node, and "
            f"every cell on it would train on cuda:0. Set {GPUS_SETTING}={need} (one per "
            "trainer.devices), or train on the CPU (trainer=default)."
        )
    if float(asked) < need:
        raise ValueError(
            f"{GPUS_SETTING}={asked} but trainer.devices={devices}: Ray shows a task the GPUs it asks "
            f"for. Set {GPUS_SETTING}={need}, or trainer.devices={asked}."
        )


def client_env(environ=None) -> dict[str, str]:
    """The MLflow client variables of the launching environment (credentials, TLS, HTTP retries):
    every ``MLFLOW_*`` but the server's own (:data:`SERVER_ONLY`)."""
    environ = os.environ if environ is None else environ
    return {k: v for k, v in environ.items() if k.startswith("MLFLOW_") and not k.startswith(SERVER_ONLY)}


def connect(launcher_cfg) -> None:
    """Under the Ray launcher, ``ray.init`` as the launcher would, with :func:`client_env` added to
    the job's ``runtime_env`` (the config's ``env_vars`` win: its ``MLFLOW_TRACKING_URI`` is
    ``tracking.uri``). The launcher then finds Ray running and joins it as it is."""
    if not is_ray(launcher_cfg):
        return
    import ray
    from omegaconf import OmegaConf

    if ray.is_initialized():
        return
    init = OmegaConf.to_container(launcher_cfg.ray.init, resolve=True) or {}
    init.setdefault("object_store_memory", PLUGIN_OBJECT_STORE)
    runtime_env = dict(init.get("runtime_env") or {})
    runtime_env["env_vars"] = {**client_env(), **(runtime_env.get("env_vars") or {})}
    init["runtime_env"] = runtime_env
    ray.init(**init)
