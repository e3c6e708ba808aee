"""Alembic environment: runs migrations on the engine that ``league.db.upgrade`` hands over.

Several processes may open a fresh database at once (every Ray worker does): the migration
runs under the database's write lock (``BEGIN IMMEDIATE`` on SQLite, an advisory lock on
PostgreSQL), and the current revision is read under it, so exactly one process migrates.
"""

from alembic import context

from league.models import Base

MIGRATION_LOCK = 0x48435350  # "HCSP": the advisory lock key on PostgreSQL

engine = context.config.attributes["engine"]
with engine.execution_options(hcsp_write=True).connect() as connection:
    context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
    with context.begin_transaction():
        if connection.dialect.name == "postgresql":
            connection.exec_driver_sql(f"SELECT pg_advisory_xact_lock({MIGRATION_LOCK})")
        context.run_migrations()
