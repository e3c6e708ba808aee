"""The smoke preset end to end, as a user runs it: `hcsp league run presets/smoke.toml` on a
local Ray it starts itself, and the same through `ray job submit --working-dir .` against a
real `ray start --head` on this machine (stopped afterwards, its temporary folder removed)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import select

from league.store.db import open_database, read_session
from league.store.models import Replay
from tests.ray_fixtures import free_port
from workers.raylocal import LOCAL_ENV
from workers.replay_read import inspect_replay, plot_replay

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
HCSP = str(BIN / "hcsp")
SMOKE = REPO / "presets" / "smoke.toml"


def clean_env(ray_tmp: str) -> dict[str, str]:
    """This test's own Ray settings (never the session cluster's address)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    return {**env, **LOCAL_ENV, "RAY_TMPDIR": ray_tmp, "PATH": f"{BIN}:{env.get('PATH', '')}"}


def check_smoke_run(db_url: str, stdout: str, stderr: str) -> None:
    final = json.loads(stdout.strip().splitlines()[-1])
    assert final["stage"] == "done" and final["members"] == 3
    assert final["jobs"] == {"queued": 0, "running": 0, "done": 10, "failed": 0}  # 3 trainings, 6 matchups, 1 Nash
    progress = [json.loads(line)["progress"] for line in stderr.splitlines() if line.startswith('{"progress"')]
    assert progress, stderr[-2000:]
    assert {"stage", "jobs", "episodes_per_s", "eta_s"} <= set(progress[-1])
    assert {p["stage"] for p in progress} >= {"train", "evaluate", "done"}
    shown = subprocess.run([HCSP, "league", "show", "--db", db_url, "--json"], capture_output=True, text=True,
                           check=True)
    [population] = json.loads(shown.stdout)["populations"]
    assert len(population["members"]) == 3 and population["meta_strategy"]["iteration"] == 3
    assert population["episodes"] == [[0, 16, 16], [16, 0, 16], [16, 16, 0]]  # 8 episodes x 2 seeds per cell


@pytest.fixture
def ray_tmp() -> Iterator[str]:
    path = tempfile.mkdtemp(prefix="hr", dir="/tmp")  # short: Ray's socket paths must stay under 107 bytes
    yield path
    shutil.rmtree(path, ignore_errors=True)  # with it the cluster's stale ray_current_cluster file


def test_smoke_preset_through_hcsp_league_run(tmp_path, ray_tmp):
    db = f"sqlite:///{tmp_path / 'league.db'}"
    out = subprocess.run([HCSP, "league", "run", str(SMOKE), "--db", db, "--artifacts", str(tmp_path / "art"),
                          "--cpus", "2"], cwd=tmp_path, env=clean_env(ray_tmp), capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    started = next(line for line in out.stderr.splitlines() if line.startswith('{"run"'))
    assert json.loads(started)["ray"].startswith("local ray on 127.0.0.1")
    # the finished run's file alone holds it: copied without its -wal, it shows the run
    (tmp_path / "copy").mkdir()
    shutil.copyfile(tmp_path / "league.db", tmp_path / "copy" / "league.db")
    check_smoke_run(f"sqlite:///{tmp_path / 'copy' / 'league.db'}", out.stdout, out.stderr)
    check_smoke_run(db, out.stdout, out.stderr)
    assert len(list((tmp_path / "art" / "flat").glob("*.pt"))) == 3
    # the run leaves MCAP replays of sampled matchup episodes, registered for the API, that the
    # replay commands read and draw
    engine = open_database(db)
    with read_session(engine) as session:
        replays = session.scalars(select(Replay)).all()
    assert replays
    for row in replays:
        path = tmp_path / "art" / row.path
        assert path.stat().st_size == row.size_bytes and row.meta["run"] == "smoke"
        inspected = inspect_replay(path)
        assert inspected["outcome"]["reason"] == row.meta["reason"]
    assert plot_replay(tmp_path / "art" / replays[0].path, tmp_path / "rally.png").stat().st_size > 10_000


def _processes_under(folder: str) -> list[int]:
    """Processes whose command line names ``folder`` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().decode(errors="replace")
        except OSError:  # gone meanwhile, or not ours to read
            continue
        if folder in cmdline:
            found.append(int(entry.name))
    return found


@pytest.fixture
def ray_head(ray_tmp) -> Iterator[str]:
    """A real `ray start --head` on 127.0.0.1 with its dashboard (the job server); its address."""
    dashboard = free_port()
    env = clean_env(ray_tmp)
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", "--block", "--node-ip-address=127.0.0.1", "--port=0", "--num-cpus=2",
         "--include-dashboard=true", "--dashboard-host=127.0.0.1", f"--dashboard-port={dashboard}",
         f"--dashboard-agent-listen-port={free_port()}", f"--ray-client-server-port={free_port()}"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    address = f"http://127.0.0.1:{dashboard}"
    try:
        for line in head.stdout:
            if "will now block forever" in line:
                break
        else:
            raise AssertionError("ray start --head exited before the cluster was up")
        yield address
    finally:
        head.send_signal(signal.SIGTERM)  # --block: ray start stops what it started
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()
        for pid in _processes_under(ray_tmp):  # anything of this cluster still alive (only ours: its own folder)
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def test_smoke_preset_through_ray_job_submit(tmp_path, ray_tmp, ray_head):
    db = f"sqlite:///{tmp_path / 'league.db'}"
    out = subprocess.run(
        [str(BIN / "ray"), "job", "submit", "--address", ray_head, "--working-dir", ".", "--",
         "hcsp", "league", "run", "presets/smoke.toml", "--db", db, "--artifacts", str(tmp_path / "art")],
        cwd=REPO, env=clean_env(ray_tmp), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, (out.stdout + out.stderr)[-3000:]
    assert "succeeded" in out.stdout + out.stderr
    # the job's driver log interleaves its stdout and stderr: pick out our JSON lines
    lines = [line for line in (out.stdout + out.stderr).splitlines() if line.startswith("{")]
    assert json.loads(next(line for line in lines if '"ray"' in line))["ray"].startswith("ray cluster at")
    check_smoke_run(db, next(line for line in reversed(lines) if line.startswith('{"run"')), "\n".join(lines))
