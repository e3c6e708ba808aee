"""Alembic migrations for the league database (run by ``league.db.upgrade``)."""
