"""Under the Ray launcher, fail in seconds on a Ray head that does not answer.

``ray.init`` retries an address that does not answer for minutes; the sweep checks it before it opens
its parent run. A TCP connect to the head's GCS port is the check: it tells a wrong host or port from
a running cluster (a token or version mismatch, which ``ray.init`` reports at once, is left to it).
"""

from __future__ import annotations

import socket

RAY_LAUNCHER = "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
SETTING = "hydra.launcher.ray.init.address"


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
    if launcher_cfg.get("_target_") != RAY_LAUNCHER:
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
