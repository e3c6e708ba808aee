"""The image's Python environment, built here without Docker: the files deploy/Dockerfile copies,
laid out as it lays them out, a fresh virtual environment, the requirements/install.sh steps its
RUN lines call, and its ENV; then `hcsp --help` and a tiny league run in it.

What differs from a real build: torch's index. The image takes the pin from PyTorch's CPU index
(or PyPI's CUDA build); this machine's pip resolves the same pin to a CPU build on local disk,
as `make install` does (TORCH_INDEX unset). And two pip settings that change how, not what, it
installs: pip's wheel cache is used (the image's PIP_NO_CACHE_DIR only keeps its layers small),
and no bytecode is compiled (PIP_COMPILE=0: minutes saved on a 2-core machine).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.deploy.dockerfile import copied_sources, install_steps, instructions, parsed
from tests.deploy.manifests import ROOT
from workers.raylocal import LOCAL_ENV

pytestmark = pytest.mark.slow

IMAGE_PIP = "/opt/hcsp/bin/pip"  # the Dockerfile's virtual environment
TINY = """
[run]
name = "tiny"
seed = 0

[workers]
rollout_workers = 2
cpus_per_worker = 1
games_per_worker = 4

[population]
name = "flat"
solver = "psro_nash"
size = 2

[train]
iterations = 1
rollout_steps = 8

[train.ppo]
hidden = [16, 16]
minibatches = 1
epochs = 1

[evaluation]
episodes = 4
seeds = 1
budget_episodes = 16
nash_average = false

[replays]
rate = 0.5
"""


def lay_out_the_image(app: Path) -> None:
    """What the Dockerfile's COPY instructions put in its WORKDIR."""
    skip = shutil.ignore_patterns("__pycache__", "*.pyc")
    for source in copied_sources():
        src = ROOT / source
        if src.is_dir():
            shutil.copytree(src, app / source, ignore=skip)
        else:
            shutil.copy2(src, app / source)


def image_env(venv: Path, ray_tmp: str) -> dict[str, str]:
    """The Dockerfile's ENV with its virtual environment put at ``venv``, and a loopback Ray."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RAY_", "VIRTUAL_ENV", "PYTHON"))}
    env.update(parsed().envs)
    env.update({"VIRTUAL_ENV": str(venv), "PATH": f"{venv / 'bin'}:{os.environ.get('PATH', '')}"})
    return {**env, **LOCAL_ENV, "RAY_TMPDIR": ray_tmp}


@pytest.fixture(scope="module")
def image(tmp_path_factory) -> tuple[Path, Path]:
    """(its WORKDIR, its virtual environment), built once for this module's tests."""
    root = tmp_path_factory.mktemp("image")
    app, venv = root / "app", root / "venv"
    app.mkdir()
    lay_out_the_image(app)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    env = {k: v for k, v in image_env(venv, str(root)).items() if k not in ("TORCH_INDEX", "PIP_NO_CACHE_DIR")}
    env["PIP_COMPILE"] = "0"
    for step in install_steps(instructions("RUN")):
        args = [str(venv / "bin" / "pip") if a == IMAGE_PIP else a for a in step]
        out = subprocess.run(["requirements/install.sh", *args], cwd=app, env=env, capture_output=True, text=True,
                             timeout=900)
        assert out.returncode == 0, f"install.sh {' '.join(step)}:\n{(out.stdout + out.stderr)[-4000:]}"
    return app, venv


def run_in(image: tuple[Path, Path], args: list[str], ray_tmp: str, timeout: float) -> subprocess.CompletedProcess:
    app, venv = image
    return subprocess.run(args, cwd=app, env=image_env(venv, ray_tmp), capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def ray_tmp() -> str:
    path = tempfile.mkdtemp(prefix="hi", dir="/tmp")  # short: Ray's socket paths must stay under 107 bytes
    yield path
    shutil.rmtree(path, ignore_errors=True)


def test_the_environment_has_the_runtime_extras_and_no_dev_tools(image, ray_tmp):
    code = ("import importlib.util as u, json, sim, torch; "
            "print(json.dumps({'sim': sim.__file__, 'torch': torch.__version__, "
            "'present': [m for m in ('psycopg', 'gymnasium', 'pettingzoo', 'nashpy', 'pytest') if u.find_spec(m)]}))")
    out = run_in(image, ["python", "-c", code], ray_tmp, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    found = json.loads(out.stdout)
    assert Path(found["sim"]).is_relative_to(image[0])  # the image's copy, not this checkout
    assert found["torch"].startswith("2.13.0")
    assert found["present"] == ["psycopg", "gymnasium", "pettingzoo"]  # the image carries no dev extra


def test_hcsp_help_runs_in_the_image_environment(image, ray_tmp):
    out = run_in(image, ["hcsp", "--help"], ray_tmp, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    for group in ("league", "train", "bench", "api"):
        assert group in out.stdout


def test_a_tiny_league_runs_in_the_image_environment(image, ray_tmp):
    app, _ = image
    (app / "tiny.toml").write_text(TINY)
    (app / "runs").mkdir(exist_ok=True)  # the image's RUN makes /app/runs, the default database's folder
    db = f"sqlite:///{app / 'runs' / 'league.db'}"
    out = run_in(image, ["hcsp", "league", "run", "tiny.toml", "--db", db, "--artifacts", str(app / "runs" / "tiny"),
                         "--cpus", "2"], ray_tmp, timeout=600)
    assert out.returncode == 0, out.stderr[-4000:]
    final = json.loads(out.stdout.strip().splitlines()[-1])
    assert final["stage"] == "done" and final["members"] == 2
    assert final["jobs"]["failed"] == 0 and final["jobs"]["queued"] == 0 and final["jobs"]["done"] >= 3
    assert len(list((app / "runs" / "tiny" / "flat").glob("*.pt"))) == 2
