"""Small league fixtures shared by the tests: a run with a few policies."""

from __future__ import annotations

import sqlalchemy as sa

from league.store.db import write_session
from league.store.registry import create_run, register_policy


def seed_policies(engine: sa.Engine, count: int, run_name: str = "test-run") -> tuple[int, list[int]]:
    """A run and ``count`` high-level policies; returns (run id, policy ids)."""
    with write_session(engine) as session:
        run = create_run(session, run_name)
        ids = [register_policy(session, run.id, f"hl-{k}", "high_level", stage=2).id for k in range(count)]
        return run.id, ids
