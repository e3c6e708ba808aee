"""`make test` runs the PostgreSQL tests when a local server answers (tests/conftest.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import LOCAL_POSTGRES_URL, POSTGRES_ENV, local_postgres

ROOT = Path(__file__).resolve().parents[1]


def _url_after_conftest(env: dict[str, str]) -> str | None:
    code = f"import os, tests.conftest; print(os.environ.get({POSTGRES_ENV!r}, '<unset>'))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         check=True, timeout=120).stdout.strip()
    return None if out == "<unset>" else out


def test_no_server_on_a_closed_port_means_no_url():
    assert local_postgres("postgresql+psycopg://postgres@127.0.0.1:1/test", timeout_s=0.5) is None


def test_the_tests_take_the_local_server_when_one_answers_and_the_variable_is_unset():
    env = {k: v for k, v in os.environ.items() if k != POSTGRES_ENV}
    expected = LOCAL_POSTGRES_URL if local_postgres() is not None else None
    assert _url_after_conftest(env) == expected
    if expected is None:
        pytest.skip(f"no PostgreSQL answers at {LOCAL_POSTGRES_URL}: only the fallback was checked")


def test_an_empty_variable_keeps_the_postgres_tests_off():
    env = {**os.environ, POSTGRES_ENV: ""}
    assert _url_after_conftest(env) == ""
