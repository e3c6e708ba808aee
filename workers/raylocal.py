"""Connecting to Ray: a cluster when an address is given, else a local instance on loopback only.

`ray.init(_node_ip_address="127.0.0.1")` alone is not enough on Linux: Ray resolves a loopback
node address to the machine's outward IP (`services.resolve_ip_for_localhost`) and its gRPC
servers then listen on every interface. With `RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0` Ray takes the
node's IP to be loopback (`services.get_node_ip_address`), and every server it starts (GCS,
raylet, core workers, agents) listens on 127.0.0.1 only; checked with `ss -ltnp`.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

LOOPBACK = "127.0.0.1"
LOCAL_ENV: Mapping[str, str] = {
    "RAY_USAGE_STATS_ENABLED": "0",
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
}


def local_env() -> dict[str, str]:
    """Environment for a loopback-only Ray (local instance or `ray start --head`): Ray's
    settings above and a short RAY_TMPDIR (Ray's socket paths must stay under 107 bytes)."""
    tmp = os.environ.get("RAY_TMPDIR") or str(Path(tempfile.gettempdir()) / "hcsp-ray")
    Path(tmp).mkdir(parents=True, exist_ok=True)
    return {**LOCAL_ENV, "RAY_TMPDIR": tmp}


def connect(address: str | None = None, num_cpus: int | None = None) -> str:
    """Join the cluster at ``address`` (``auto``: the one this process runs in, as inside
    ``ray job submit``), else start a local Ray with ``num_cpus`` CPUs (default: the machine's)
    listening on loopback only. Does nothing when this process is already connected. Returns
    a description of where it runs."""
    address = address or os.environ.get("RAY_ADDRESS")  # `ray job submit` sets it for the entrypoint
    if address is None:
        for key, value in local_env().items():
            os.environ.setdefault(key, value)
    import ray
    from ray._private import ray_constants

    if ray.is_initialized():
        return "ray already connected"
    if address is not None:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
        return f"ray cluster at {address}"
    if ray_constants.ENABLE_RAY_CLUSTER:
        raise RuntimeError("ray was imported before RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 was set: a local Ray would "
                           "listen on every interface; call connect() (or set the variable) before importing ray")
    # address="local": a new instance, never a cluster a stale ray_current_cluster file points to
    ray.init(address="local", num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
             _node_ip_address=LOOPBACK, log_to_driver=False)
    return f"local ray on {LOOPBACK} with {num_cpus or os.cpu_count()} CPUs"
