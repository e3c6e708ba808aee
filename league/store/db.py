"""Opening the league database: the URL, the engine, the schema upgrade, and transactions.

SQLite (a file in the run directory, the default) runs in WAL mode with a busy timeout, and its
write transactions start with ``BEGIN IMMEDIATE`` so that two writers queue on the lock instead
of failing when a read snapshot goes stale. PostgreSQL is for clusters. The schema is created or
upgraded through Alembic when the database is opened, unless the opener asks for it as it is (a
reader that must not change the file: ``read_only``, or ``upgrade_schema`` false).
"""

from __future__ import annotations

import functools
import os
import random
import time
import urllib.parse
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import sqlalchemy as sa
from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import event
from sqlalchemy.engine import Engine
from sqlalchemy.exc import ArgumentError, DatabaseError, DBAPIError, NoSuchModuleError, OperationalError
from sqlalchemy.orm import Session

from league.store.errors import DatabaseUnavailable
from sim.errors import UserError
from sim.extras import EXTRA_OF, missing_extra

ENV_URL = "HCSP_DATABASE_URL"
DEFAULT_FILE = "league.db"
SUPPORTED_BACKENDS = ("sqlite", "postgresql")
SQLITE_BUSY_TIMEOUT_MS = 30_000
MIGRATIONS = Path(__file__).with_name("migrations")
# PostgreSQL SQLSTATEs worth retrying: serialization failure, deadlock, and lost connections.
TRANSIENT_PG_CODES = ("40001", "40P01", "57P01", "08000", "08003", "08006")

# What a read-only command says when the database is not there yet.
CREATE_HINT = ("`hcsp league run CONFIG` creates it (e.g. `hcsp league run presets/smoke.toml`); or name an existing "
               "one with --db URL or $HCSP_DATABASE_URL")
# What the commands that only read say of a database they cannot read as it is
READ_HINT = ("`hcsp league run CONFIG` creates a league database, and upgrades an older one (e.g. `hcsp league run "
             "presets/smoke.toml`); or name another with --db URL or $HCSP_DATABASE_URL")

T = TypeVar("T")


def database_url(url: str | None = None, run_dir: str | Path = "runs", create: bool = True) -> str:
    """The URL to open: ``url`` (``--db``), else ``$HCSP_DATABASE_URL``, else a SQLite file in
    ``run_dir`` (whose folder is made only when ``create``). A malformed URL or an unsupported
    backend is a ``UserError`` naming it."""
    chosen = url or os.environ.get(ENV_URL)
    if not chosen:
        path = Path(run_dir) / DEFAULT_FILE
        if create:
            path.parent.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{path}"
    try:
        parsed = sa.engine.make_url(chosen)
    except (ArgumentError, ValueError) as exc:
        raise UserError(
            f"malformed database URL {chosen!r} ({exc}): expected e.g. sqlite:///runs/league.db "
            "or postgresql+psycopg://user@host:5432/db"
        ) from exc
    shown = parsed.render_as_string(hide_password=True)
    if parsed.get_backend_name() not in SUPPORTED_BACKENDS:
        raise UserError(
            f"unsupported database backend {parsed.get_backend_name()!r} in database URL {shown!r}; "
            f"use one of {', '.join(SUPPORTED_BACKENDS)}"
        )
    if parsed.get_backend_name() == "sqlite" and (parsed.host or parsed.username or parsed.port):
        raise UserError(
            f"database URL {shown!r} names a host ({parsed.host!r}), which a SQLite file has none of (its part "
            "before the path would be dropped); name the file after three slashes: sqlite:///relative.db (from "
            "the current folder) or sqlite:////absolute.db"
        )
    try:
        dialect = parsed.get_dialect()
    except NoSuchModuleError as exc:
        raise UserError(f"unknown database driver {parsed.drivername!r} in database URL {shown!r}") from exc
    try:
        dialect.import_dbapi()  # the driver itself; psycopg (postgresql+psycopg) comes with an extra
    except ModuleNotFoundError as exc:
        if exc.name in EXTRA_OF:
            raise UserError(str(missing_extra(exc.name, f"database URL {shown!r}"))) from exc
        raise UserError(f"database URL {shown!r} needs the module {exc.name!r}, which is not installed") from exc
    return chosen


def make_engine(url: str, busy_timeout_ms: int = SQLITE_BUSY_TIMEOUT_MS, read_only: bool = False) -> Engine:
    """An engine for ``url`` with the SQLite pragmas and transaction handling set (no schema
    work). ``busy_timeout_ms``: how long a SQLite statement waits for another writer's lock.
    ``read_only`` opens a SQLite file with ``mode=ro`` and leaves its journal mode as it is, so
    that nothing this engine does can change the file."""
    parsed = sa.engine.make_url(url)
    if parsed.get_backend_name() == "sqlite":
        file_backed = parsed.database not in (None, "", ":memory:")
        if read_only and file_backed:
            url = _read_only_sqlite_url(parsed)
        engine = sa.create_engine(url, connect_args={"timeout": busy_timeout_ms / 1000})
        _configure_sqlite(engine, busy_timeout_ms, wal=file_backed and not read_only)
        return engine
    return sa.create_engine(url, pool_pre_ping=True)


def _read_only_sqlite_url(parsed: sa.URL) -> sa.URL:
    """The SQLite URI form of a file URL with ``mode=ro`` (pysqlite passes it on with ``uri=true``)."""
    if parsed.database.startswith("file:"):
        raise UserError(f"database URL {parsed.render_as_string()!r} is already a SQLite URI: name the file "
                        "(sqlite:///PATH) for a read-only opening")
    location = urllib.parse.quote(parsed.database)
    return parsed.set(database=f"file:{location}", query={**parsed.query, "mode": "ro", "uri": "true"})


def _configure_sqlite(engine: Engine, busy_timeout_ms: int, wal: bool) -> None:
    @event.listens_for(engine, "connect")
    def on_connect(dbapi_connection, _record) -> None:
        # Let SQLAlchemy emit BEGIN itself (pysqlite's implicit BEGIN would defeat IMMEDIATE).
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        if wal:  # the journal mode is stored in the file: setting it writes the file
            cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA busy_timeout={busy_timeout_ms}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    @event.listens_for(engine, "begin")
    def on_begin(connection) -> None:
        immediate = connection.get_execution_options().get("hcsp_write", False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")


def alembic_config(engine: Engine) -> Config:
    """Alembic configured in code (no alembic.ini in the working directory is needed)."""
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    config.attributes["engine"] = engine
    return config


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Create or upgrade the schema to ``revision``."""
    command.upgrade(alembic_config(engine), revision)


def schema_version(engine: Engine) -> str | None:
    """The Alembic revision the database is at (``None`` for an empty database)."""
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


@functools.cache  # the migrations are files of this code: read once per process (/health asks each time)
def known_versions() -> frozenset[str]:
    """Every schema revision this code's migrations know."""
    return frozenset(script.revision for script in ScriptDirectory(str(MIGRATIONS)).walk_revisions())


@functools.cache
def head_version() -> str:
    script = ScriptDirectory(str(MIGRATIONS))
    return script.get_current_head()


def checkpoint_wal(url: str | None = None, run_dir: str | Path = "runs") -> None:
    """Moves everything a SQLite database's WAL holds into the file itself and empties the WAL, so
    the file alone holds every row (a finished run's file copied without its -wal shows the run).
    Other databases have nothing to do. Run it once the processes that wrote are gone."""
    import sqlite3

    path = sqlite_file(database_url(url, run_dir, create=False))
    if path is None or not Path(path).is_file():
        return
    connection = sqlite3.connect(path, timeout=SQLITE_BUSY_TIMEOUT_MS / 1000)
    try:
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    finally:
        connection.close()


def open_database(
    url: str | None = None,
    run_dir: str | Path = "runs",
    create: bool = True,
    *,
    upgrade_schema: bool = True,
    read_only: bool = False,
    create_hint: str = CREATE_HINT,
) -> Engine:
    """Resolve the URL, connect, and bring the schema to the newest migration. With ``create``
    false (the commands that only read) a database that does not exist yet, or holds no league
    tables, is a ``UserError`` naming it and ``create_hint`` (how to create one): a read never
    creates a database. With ``upgrade_schema`` false an older schema is such an error too, and
    nothing is migrated. ``read_only`` (no creating, no upgrading) opens a SQLite file read-only
    (``make_engine``)."""
    if read_only:
        create = upgrade_schema = False
    resolved = database_url(url, run_dir, create=create)
    if not create and (missing := _missing_sqlite_file(resolved)) is not None:
        raise UserError(f"database {str(missing)!r} does not exist ({missing.resolve()}); {create_hint}")
    if create and (missing := _missing_sqlite_file(resolved)) is not None and not missing.parent.is_dir():
        raise UserError(f"database {str(missing)!r} cannot be created: its folder {str(missing.parent)!r} does not "
                        "exist (create it, or name another database with --db URL or $HCSP_DATABASE_URL)")
    engine = make_engine(resolved, read_only=read_only)
    shown = sa.engine.make_url(resolved).render_as_string(hide_password=True)
    try:
        if sqlite_file(resolved) is not None and (damage := with_retry(lambda: _sqlite_damage(engine))) is not None:
            raise UserError(f"database {shown!r} is damaged (SQLite's quick check: {damage}); restore it from a "
                            "copy, or name another database")
        version = with_retry(lambda: schema_version(engine))
        if not create and version is None:
            raise UserError(f"database {shown!r} holds no league (no tables yet); {create_hint}")
        if version is not None and version not in known_versions():
            raise UserError(f"database {shown!r} is at schema revision {version!r}, which this hcsp does not know "
                            f"(its newest is {head_version()!r}): a newer hcsp made it; open it with that one, "
                            "or name another database")
        if not upgrade_schema and version != head_version():
            raise UserError(f"database {shown!r} is at schema revision {version!r}, older than this hcsp's "
                            f"{head_version()!r}; {create_hint}")
        if upgrade_schema:
            with_retry(lambda: upgrade(engine))
    except UserError:
        engine.dispose()
        raise
    except (OperationalError, DatabaseUnavailable) as exc:
        engine.dispose()
        raise UserError(f"cannot open database {shown!r}: {getattr(exc, 'orig', exc)}") from exc
    except DatabaseError as exc:  # SQLite's "file is not a database", "database disk image is malformed"
        engine.dispose()
        raise UserError(f"database {shown!r} is not a league database: {exc.orig} (a corrupted file, or not "
                        "SQLite)") from exc
    return engine


def _sqlite_damage(engine: Engine) -> str | None:
    """SQLite's ``PRAGMA quick_check`` of a database file (its pages and their links, in one pass):
    the first problem it finds, or None. A file damaged past its header opens, and then gives wrong
    rows or odd errors wherever a command reads the damaged pages."""
    with engine.connect() as connection:
        found = [row[0] for row in connection.exec_driver_sql("PRAGMA quick_check(1)")]
    return None if found == ["ok"] else " ".join(" ".join(found).split())  # one line


def sqlite_file(url: str) -> Path | None:
    """The file a SQLite URL names (None for other backends and an in-memory database)."""
    parsed = sa.engine.make_url(url)
    if parsed.get_backend_name() != "sqlite" or parsed.database in (None, "", ":memory:"):
        return None
    return Path(parsed.database)


def _missing_sqlite_file(url: str) -> Path | None:
    """The file a SQLite URL names, when it does not exist."""
    path = sqlite_file(url)
    return None if path is None or path.exists() else path


@contextmanager
def write_session(engine: Engine) -> Iterator[Session]:
    """One write transaction: commits on success, rolls back on error. On SQLite it takes the
    write lock up front (``BEGIN IMMEDIATE``); on PostgreSQL it is an ordinary transaction."""
    writer = engine.execution_options(hcsp_write=True)
    with Session(writer, expire_on_commit=False) as session, session.begin():
        yield session


@contextmanager
def write_connection(engine: Engine) -> Iterator[sa.Connection]:
    """``write_session`` without the ORM: one Core transaction that takes the write lock first."""
    with engine.execution_options(hcsp_write=True).begin() as conn:
        yield conn


@contextmanager
def read_session(engine: Engine) -> Iterator[Session]:
    with Session(engine, expire_on_commit=False) as session, session.begin():
        yield session


def is_transient(exc: BaseException) -> bool:
    """Whether retrying the same transaction may succeed (lock contention, lost connection)."""
    if not isinstance(exc, DBAPIError):
        return False
    if exc.connection_invalidated:
        return True
    code = getattr(exc.orig, "sqlstate", None)
    if code in TRANSIENT_PG_CODES:
        return True
    message = str(exc.orig).lower()
    return "database is locked" in message or "database is busy" in message


def with_retry(fn: Callable[[], T], attempts: int = 8, base_delay_s: float = 0.05) -> T:
    """Call ``fn`` (a whole transaction), retrying transient database errors with jittered
    exponential backoff. Other errors propagate as they are; a transient error that outlasts
    every attempt becomes ``DatabaseUnavailable``."""
    for attempt in range(attempts):
        try:
            return fn()
        except DBAPIError as exc:
            if not is_transient(exc):
                raise
            if attempt == attempts - 1:
                raise DatabaseUnavailable(f"database still unavailable after {attempts} attempts: {exc.orig}") from exc
            time.sleep(base_delay_s * (2**attempt) * (0.5 + random.random()))
    raise ValueError(f"attempts must be at least 1, got {attempts}")
