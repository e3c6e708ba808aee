"""A seeded league per test, on a SQLite file and (when HCSP_TEST_POSTGRES_URL is set) in a fresh
PostgreSQL schema, clients of the app over it (FastAPI's TestClient), and uvicorn serving an app
on a free loopback port for the tests that need a real HTTP server."""

from __future__ import annotations

import socket
import threading
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
import sqlalchemy as sa
import uvicorn
from fastapi import FastAPI

from api.app import create_app
from api.timeouts import TimedH11Protocol
from league.store.db import open_database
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


@contextmanager
def serving(app: FastAPI) -> Iterator[str]:
    """uvicorn serving ``app`` on a free 127.0.0.1 port, in a thread, as `hcsp api` serves it (with
    its request timeouts); yields its base URL."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", http=TimedH11Protocol))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        while not server.started:
            assert thread.is_alive(), "uvicorn did not start"
            time.sleep(0.02)
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        sock.close()
