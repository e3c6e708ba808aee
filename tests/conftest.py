import os
import socket

from tests.ray_fixtures import set_loopback_env

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
set_loopback_env(os.environ)  # Ray on 127.0.0.1 only; must precede any import of ray

from tests.ray_fixtures import ray_cluster  # noqa: E402, F401  (the session's Ray, for every Ray test)

POSTGRES_ENV = "HCSP_TEST_POSTGRES_URL"
# The server CI uses; `make test` uses it too when one answers here (HCSP_TEST_POSTGRES_URL= turns that off).
LOCAL_POSTGRES_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def local_postgres(url: str = LOCAL_POSTGRES_URL, timeout_s: float = 2.0) -> str | None:
    """`url` when a PostgreSQL server there accepts a connection to its database, else None."""
    import sqlalchemy as sa

    parsed = sa.engine.make_url(url)
    try:
        socket.create_connection((parsed.host, parsed.port), timeout=timeout_s).close()
        import psycopg

        psycopg.connect(host=parsed.host, port=parsed.port, user=parsed.username, dbname=parsed.database,
                        connect_timeout=max(1, round(timeout_s))).close()
    except Exception:  # refused, timed out, no driver, no such role or database
        return None
    return url


if POSTGRES_ENV not in os.environ and (found := local_postgres()) is not None:
    os.environ[POSTGRES_ENV] = found


# Under `pytest -n 2` (pytest-xdist, `make test`): the tests that start Ray clusters or whole
# league runs take one worker in turn (one of them at a time, as they would run alone), and the
# rest share both workers.
HEAVY = ("tests/e2e/", "tests/deploy/test_image_env.py", "tests/league/studies/test_reproduce.py")


def pytest_collection_modifyitems(config, items):
    import pytest

    for item in items:
        path = item.nodeid.split("::")[0]
        if "ray_cluster" in getattr(item, "fixturenames", ()) or path.startswith(HEAVY):
            item.add_marker(pytest.mark.xdist_group("heavy"))
