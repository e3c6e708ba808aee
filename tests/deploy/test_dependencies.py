"""The dependency lists say what each part needs: test-only and optional packages are extras,
the rooms that can do without them import without them, and a missing one is an error that
names the extra that installs it."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from sim.extras import EXTRA_OF

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]
OPTIONAL = {"gymnasium", "pettingzoo", "psycopg", "nashpy"}


def name_of(requirement: str) -> str:
    """The distribution a requirement line names (PEP 508: the name comes first)."""
    return re.match(r"[A-Za-z0-9._-]+", requirement).group(0).lower().replace("_", "-")


def test_runtime_dependencies_leave_out_test_only_and_optional_packages():
    runtime = {name_of(line) for line in PROJECT["dependencies"]}
    assert not runtime & OPTIONAL, f"runtime dependencies still list {sorted(runtime & OPTIONAL)}"


def test_nashpy_is_a_dev_dependency_because_only_a_test_uses_it():
    assert "nashpy" in {name_of(line) for line in PROJECT["optional-dependencies"]["dev"]}
    users = [str(p.relative_to(ROOT)) for room in ("sim", "workers", "league", "api")
             for p in (ROOT / room).rglob("*.py") if re.search(r"^\s*(import|from) nashpy\b", p.read_text(), re.M)]
    assert users == [], f"{users} import nashpy, a dev-only dependency"


def test_each_optional_module_is_installed_by_the_extra_its_error_names():
    extras = PROJECT["optional-dependencies"]
    for module, extra in EXTRA_OF.items():
        assert extra in extras, f"sim.extras names an extra {extra!r} that pyproject.toml lacks"
        assert module in {name_of(line) for line in extras[extra]}, f"extra {extra!r} does not install {module}"


def test_license_is_an_spdx_expression_with_a_setuptools_that_reads_it():
    assert PROJECT["license"] == "MIT"
    [setuptools] = [r for r in PYPROJECT["build-system"]["requires"] if name_of(r) == "setuptools"]
    minimum = re.search(r">=\s*(\d+)", setuptools)
    assert minimum and int(minimum.group(1)) >= 77, f"{setuptools!r}: SPDX license strings need setuptools>=77"


def run_blocked(blocked: list[str], code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter in which importing any of ``blocked`` fails as if it
    were not installed (``None`` in ``sys.modules`` makes ``import`` raise ModuleNotFoundError)."""
    prelude = f"import sys\nfor name in {blocked!r}:\n    sys.modules[name] = None\n"
    return subprocess.run([sys.executable, "-c", prelude + code], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


def test_sim_imports_without_gymnasium_pettingzoo_torch_or_ray():
    code = """
import importlib, pkgutil, sim
wrappers = {"sim.gym_env", "sim.pettingzoo_env"}
names = [m.name for m in pkgutil.walk_packages(sim.__path__, "sim.") if m.name not in wrappers]
for name in names:
    importlib.import_module(name)
print(len(names))
"""
    out = run_blocked(["gymnasium", "pettingzoo", "torch", "ray"], code)
    assert out.returncode == 0, out.stderr[-3000:]
    assert int(out.stdout) >= 15  # the whole room, not an empty walk


@pytest.mark.parametrize("module", ["sim.gym_env", "sim.pettingzoo_env"])
def test_an_env_wrapper_without_its_extra_names_the_extra(module):
    out = run_blocked(["gymnasium", "pettingzoo"], f"""
from sim.extras import MissingExtra
try:
    import {module}
except MissingExtra as exc:
    print(exc)
""")
    assert out.returncode == 0, out.stderr[-3000:]
    assert module in out.stdout and "pip install 'hcsp[envs]'" in out.stdout


def test_a_postgresql_url_without_the_driver_names_the_postgres_extra():
    out = run_blocked(["psycopg"], """
from league.store.db import database_url
from sim.errors import UserError
try:
    database_url("postgresql+psycopg://u:secret@db:5432/hcsp")
except UserError as exc:
    print(exc)
""")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "needs psycopg" in out.stdout and "pip install 'hcsp[postgres]'" in out.stdout
    assert "secret" not in out.stdout  # the password stays hidden


def test_hcsp_league_run_without_the_driver_stops_before_ray_with_the_extra_named(tmp_path):
    out = run_blocked(["psycopg"], f"""
from league.cli import main
sys.exit(main(["league", "run", "presets/smoke.toml", "--db", "postgresql+psycopg://u@db/hcsp",
               "--artifacts", {str(tmp_path)!r}]))
""")
    assert out.returncode == 2, out.stderr[-3000:]
    assert "hcsp: error:" in out.stderr and "hcsp[postgres]" in out.stderr and "Traceback" not in out.stderr
    assert "\"ray\"" not in out.stderr  # stopped before Ray started (its first line names where Ray runs)
