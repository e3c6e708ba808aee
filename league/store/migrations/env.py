"""Alembic environment: runs migrations on the engine that ``league.store.db.upgrade`` hands over.

Several processes may open a fresh database at once (every Ray worker does), so the whole
upgrade is one transaction that holds the database's write lock from before the current
revision is read until the last migration is committed (``BEGIN IMMEDIATE`` on SQLite, an
advisory lock on PostgreSQL): exactly one process migrates, the others then find the head.
The transaction is opened here, outside Alembic, because Alembic treats SQLite as having no
transactional DDL and would otherwise commit (and let the lock go) after each migration while
still holding the plan it made from the revision it read first.
"""

from alembic import context

from league.store.models import Base

MIGRATION_LOCK = 0x48435350  # "HCSP": the advisory lock key on PostgreSQL

engine = context.config.attributes["engine"]
with engine.execution_options(hcsp_write=True).connect() as connection, connection.begin():
    if connection.dialect.name == "postgresql":
        connection.exec_driver_sql(f"SELECT pg_advisory_xact_lock({MIGRATION_LOCK})")
    context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
    context.run_migrations()
