"""Opening the database: URL resolution, pragmas, and migrations on an empty database."""

from __future__ import annotations

import sqlite3
import threading

import numpy as np
import pytest
import sqlalchemy as sa

from league.store.db import (
    database_url,
    head_version,
    make_engine,
    open_database,
    schema_version,
    upgrade,
    with_retry,
    write_session,
)
from league.store.errors import DatabaseUnavailable
from league.store.models import Base
from league.store.registry import create_run
from sim.errors import UserError


def test_migration_upgrades_an_empty_database_to_every_model_table(db_url):
    engine = make_engine(db_url)
    assert schema_version(engine) is None
    assert sa.inspect(engine).get_table_names() == []
    upgrade(engine)
    assert schema_version(engine) == head_version()
    tables = set(sa.inspect(engine).get_table_names())
    assert tables == set(Base.metadata.tables) | {"alembic_version"}
    for name, table in Base.metadata.tables.items():
        columns = {c["name"] for c in sa.inspect(engine).get_columns(name)}
        assert columns == {c.name for c in table.columns}, name
    engine.dispose()


def test_opening_twice_is_a_no_op_at_head(db_url):
    open_database(db_url).dispose()
    engine = open_database(db_url)
    assert schema_version(engine) == head_version()
    engine.dispose()


def test_sqlite_runs_in_wal_mode_with_a_busy_timeout_and_foreign_keys(sqlite_url):
    engine = open_database(sqlite_url)
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 1000
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    engine.dispose()


def test_url_precedence_flag_then_environment_then_run_directory(tmp_path, monkeypatch):
    monkeypatch.setenv("HCSP_DATABASE_URL", "sqlite:///from-env.db")
    assert database_url("sqlite:///from-flag.db") == "sqlite:///from-flag.db"
    assert database_url(None) == "sqlite:///from-env.db"
    monkeypatch.delenv("HCSP_DATABASE_URL")
    assert database_url(None, run_dir=tmp_path / "run") == f"sqlite:///{tmp_path / 'run' / 'league.db'}"
    assert (tmp_path / "run").is_dir()


@pytest.mark.parametrize(
    ("url", "named"),
    [
        ("not a url", "'not a url'"),
        ("mysql://u@h/db", "'mysql'"),
        ("sqlite//missing-colon", "sqlite//missing"),
        ("postgresql://u@h:port/db", "'postgresql://u@h:port/db'"),
        ("postgresql+nodriver://u@h/db", "'postgresql\\+nodriver'"),
    ],
)
def test_malformed_or_unsupported_url_is_a_clear_error_naming_it(url, named):
    with pytest.raises(UserError, match=named):
        database_url(url)


def test_unreachable_postgres_is_a_user_error_naming_the_url():
    with pytest.raises(UserError, match="127.0.0.1:1"):
        open_database("postgresql+psycopg://nobody@127.0.0.1:1/none?connect_timeout=2")


def _open(url: str) -> str | None:
    engine = open_database(url)
    version = schema_version(engine)
    engine.dispose()
    return version


@pytest.mark.slow
def test_processes_opening_a_fresh_database_at_once_migrate_it_once(db_url, processes):
    versions = processes.map(_open, [db_url] * 8, chunksize=1)
    assert versions == [head_version()] * 8


@pytest.mark.slow
def test_no_process_replays_a_migration_another_committed_while_it_waited(tmp_path, processes):
    # The race needs one process to read the revision while another is between two migrations,
    # so it shows up once in a few tens of fresh files (it did when each migration let the
    # write lock go): twenty fresh SQLite files, eight processes on each.
    for index in range(20):
        url = f"sqlite:///{tmp_path / f'league-{index}.db'}"
        assert processes.map(_open, [url] * 8, chunksize=1) == [head_version()] * 8, url


def _insert_run(engine: sa.Engine, name: str) -> int:
    with write_session(engine) as session:
        return create_run(session, name).id


def test_a_write_blocked_by_another_writer_is_retried_until_the_lock_goes(sqlite_url):
    open_database(sqlite_url).dispose()
    engine = make_engine(sqlite_url, busy_timeout_ms=20)
    path = sqlite_url.removeprefix("sqlite:///")
    blocker = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    blocker.execute("BEGIN IMMEDIATE")
    release = threading.Timer(0.3, blocker.rollback)
    release.start()
    assert with_retry(lambda: _insert_run(engine, "after-the-lock"), attempts=8, base_delay_s=0.02) >= 1
    release.join()
    blocker.close()
    engine.dispose()


def test_a_lock_that_never_goes_is_a_clear_error_after_the_last_attempt(sqlite_url):
    open_database(sqlite_url).dispose()
    engine = make_engine(sqlite_url, busy_timeout_ms=10)
    blocker = sqlite3.connect(sqlite_url.removeprefix("sqlite:///"), isolation_level=None)
    blocker.execute("BEGIN IMMEDIATE")
    with pytest.raises(DatabaseUnavailable, match="after 3 attempts: database is locked"):
        with_retry(lambda: _insert_run(engine, "never"), attempts=3, base_delay_s=0.01)
    blocker.rollback()
    blocker.close()
    engine.dispose()


@pytest.mark.postgres
def test_a_dropped_postgres_connection_is_replaced(postgres_url):
    engine = open_database(postgres_url)
    with engine.connect() as conn:
        pid = conn.exec_driver_sql("SELECT pg_backend_pid()").scalar()
    admin = sa.create_engine(postgres_url)
    with admin.begin() as conn:
        assert conn.exec_driver_sql(f"SELECT pg_terminate_backend({pid})").scalar()
    admin.dispose()
    assert with_retry(lambda: _insert_run(engine, "after-the-drop")) >= 1
    engine.dispose()


def _one_line_error(argv: list[str], capsys) -> str:
    from league.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("hcsp: error: ") and err.count("\n") == 1, err
    return err


def test_a_database_of_a_newer_schema_is_one_clear_error_from_show_and_api(db_url, capsys):
    engine = open_database(db_url)
    with engine.begin() as conn:
        conn.execute(sa.text("UPDATE alembic_version SET version_num = 'f00d_from_a_newer_hcsp'"))
    engine.dispose()
    for argv in (["league", "show", "--db", db_url], ["api", "--db", db_url, "--port", "0"]):
        err = _one_line_error(argv, capsys)
        assert "'f00d_from_a_newer_hcsp'" in err and head_version() in err and "newer" in err
    with pytest.raises(UserError, match="f00d_from_a_newer_hcsp"):
        open_database(db_url)


def _spoilt(tmp_path, how: str):
    path = tmp_path / f"{how}.db"
    if how in ("header overwritten", "truncated"):
        open_database(f"sqlite:///{path}").dispose()
        data = path.read_bytes()
        data = data[:16] + b"\xa5" * 84 + data[100:] if how == "header overwritten" else data[:len(data) // 3]
        path.write_bytes(data)
    elif how == "text":
        path.write_text("runs, policies and jobs, but as prose\n" * 100)
    else:
        path.write_bytes(bytes(range(256)) * 64)
    return path


@pytest.mark.parametrize("how", ["header overwritten", "truncated", "text", "binary"])
def test_a_corrupted_or_foreign_file_is_one_clear_error_from_show_and_api(tmp_path, capsys, how):
    path = _spoilt(tmp_path, how)
    url = f"sqlite:///{path}"
    for argv in (["league", "show", "--db", url], ["api", "--db", url, "--port", "0"]):
        err = _one_line_error(argv, capsys)
        assert str(path) in err and "not a league database" in err, err
    with pytest.raises(UserError, match="not a league database"):
        open_database(url)


def test_a_database_damaged_past_its_header_is_one_line_from_every_reading_command(tmp_path, capsys):
    """Bytes overwritten across the file's pages (not its header): each reading command either still
    reads it or says in one line that it cannot; none ends in a traceback."""
    from league.cli import main
    from league.store.registry import add_member, create_population, create_run, register_policy

    good = tmp_path / "good.db"
    engine = open_database(f"sqlite:///{good}")
    with write_session(engine) as s:
        run = create_run(s, "r", {"run": {"name": "r", "note": "x" * 3000}})
        population = create_population(s, run.id, "p", "fsp")
        for k in range(40):
            add_member(s, population.id, register_policy(s, run.id, f"policy-{k}", "flat", meta={"k": "y" * 200}).id)
    engine.dispose()
    data = good.read_bytes()
    page = 4096
    outcomes = set()
    for start in np.linspace(page + 100, len(data) - 64, 10).astype(int).tolist():  # ten places across the pages
        spoilt = tmp_path / "spoilt.db"
        spoilt.write_bytes(data[:start] + b"\xff\x00\x9c" * 21 + data[start + 63:])
        for argv in (["league", "show", "--db", f"sqlite:///{spoilt}", "--json"],
                     ["report", "r", "--db", f"sqlite:///{spoilt}", "--out", str(tmp_path / "r.md")]):
            code = main(argv)  # an uncaught error fails the test here
            err = capsys.readouterr().err
            assert code in (0, 2) and (code == 0 or len(err.strip().splitlines()) == 1), (start, argv, err)
            outcomes.add(code)
    assert 2 in outcomes  # some damage was found, and said in one line
