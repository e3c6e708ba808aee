"""Alembic migrations for the league database (run by ``league.store.db.upgrade``)."""
