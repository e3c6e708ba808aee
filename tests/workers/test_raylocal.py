"""A Ray started here listens on loopback only (`workers.raylocal`): checked with `ss -ltnp`
over every process of the session's cluster (those whose command line names its session
folder, their children, and this driver)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

LOOPBACK = ("127.0.0.1:", "[::ffff:127.0.0.1]:", "[::1]:")


def _parent(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


def cluster_pids(session_dir: str) -> set[int]:
    """This driver, every process naming the session folder, and their descendants."""
    procs = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                procs[int(entry.name)] = ((entry / "cmdline").read_bytes().decode(errors="replace"),
                                          _parent(int(entry.name)))
            except (OSError, IndexError, ValueError):
                continue
    ours = {os.getpid()} | {pid for pid, (cmd, _) in procs.items() if session_dir in cmd}
    grew = True
    while grew:
        children = {pid for pid, (_, parent) in procs.items() if parent in ours} - ours
        ours |= children
        grew = bool(children)
    return ours


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2)")
def test_the_session_ray_listens_on_loopback_only(ray_cluster):
    import ray

    session_dir = ray._private.worker._global_node.get_session_dir_path()
    ours = cluster_pids(session_dir)
    listening = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=True).stdout.splitlines()
    mine = []
    for line in listening:
        pids = {int(p) for p in re.findall(r"pid=(\d+)", line)}
        if pids & ours:
            mine.append(line.split()[3])
    assert len(mine) >= 3  # the GCS, the raylet and this driver's core worker at least
    assert [addr for addr in mine if not addr.startswith(LOOPBACK)] == []
