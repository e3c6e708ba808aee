"""Alembic environment: runs migrations on the engine that ``league.db.upgrade`` hands over."""

from alembic import context

from league.models import Base

engine = context.config.attributes["engine"]
with engine.connect() as connection:
    context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()
    connection.commit()
