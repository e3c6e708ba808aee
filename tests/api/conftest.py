"""A seeded league per test, on a SQLite file and (when HCSP_TEST_POSTGRES_URL is set) in a fresh
PostgreSQL schema, and clients of the app over it (FastAPI's TestClient)."""

from __future__ import annotations

import warnings
from collections.abc import Iterator

import pytest
import sqlalchemy as sa

from api.app import create_app
from league.db import open_database
from tests.api.seed import League, seed_league
from tests.league.conftest import postgres_url  # noqa: F401  (a fixture, used by name)

with warnings.catch_warnings():
    # Starlette asks for httpx2 instead of httpx; the client works the same either way.
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
    from fastapi.testclient import TestClient

TOKEN = "s3cret-token-for-tests"


@pytest.fixture
def sqlite_url(tmp_path) -> str:
    return f"sqlite:///{tmp_path / 'league.db'}"


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def engine(request) -> Iterator[sa.Engine]:
    engine = open_database(request.getfixturevalue(f"{request.param}_url"))
    yield engine
    engine.dispose()


@pytest.fixture
def league(engine) -> League:
    return seed_league(engine)


@pytest.fixture
def client(engine, league) -> Iterator[TestClient]:
    """The API with write routes disabled (no token configured)."""
    with TestClient(create_app(engine, token="")) as client:
        yield client


@pytest.fixture
def guarded_client(engine, league) -> Iterator[TestClient]:
    """The API with a bearer token configured."""
    with TestClient(create_app(engine, token=TOKEN)) as client:
        yield client
