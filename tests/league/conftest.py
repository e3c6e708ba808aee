"""Real databases for the league tests: a SQLite file per test, and a fresh PostgreSQL schema
per test when HCSP_TEST_POSTGRES_URL is set (`.ci/run` sets it, and tests/conftest.py does when a
local server answers)."""

from __future__ import annotations

import multiprocessing
import os
import uuid
from collections.abc import Iterator

import pytest
import sqlalchemy as sa

from league.store.db import open_database

POSTGRES_ENV = "HCSP_TEST_POSTGRES_URL"
PROCESSES = 8


def postgres_url_or_skip() -> str:
    url = os.environ.get(POSTGRES_ENV)
    if not url:
        pytest.skip(f"{POSTGRES_ENV} is not set and no PostgreSQL answers at 127.0.0.1:5432 (tests/conftest.py): "
                    "set it to a server's URL to run the PostgreSQL tests (.ci/run does)")
    return url


@pytest.fixture
def sqlite_url(tmp_path) -> str:
    return f"sqlite:///{tmp_path / 'league.db'}"


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """A URL whose connections see only a new, empty schema (dropped afterwards)."""
    base = postgres_url_or_skip()
    schema = f"hcsp_test_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(base)
    with admin.begin() as conn:
        conn.exec_driver_sql(f"CREATE SCHEMA {schema}")
    url = sa.engine.make_url(base).update_query_dict({"options": f"-csearch_path={schema}"})
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.begin() as conn:
            conn.exec_driver_sql(f"DROP SCHEMA {schema} CASCADE")
        admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def db_url(request) -> str:
    return request.getfixturevalue(f"{request.param}_url")


@pytest.fixture
def engine(db_url) -> Iterator[sa.Engine]:
    engine = open_database(db_url)
    yield engine
    engine.dispose()


@pytest.fixture(scope="session")
def processes() -> Iterator[multiprocessing.pool.Pool]:
    """Eight worker processes (spawned once: starting them is most of a concurrency test's time)."""
    with multiprocessing.get_context("spawn").Pool(PROCESSES) as pool:
        yield pool
