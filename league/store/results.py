"""Recording match results: one transaction per result, counted once.

The idempotency key (job id and seed) is unique in ``match_results``; the insert is
``INSERT ... ON CONFLICT (idempotency_key) DO NOTHING``, so a retried job (or a result sent
twice) leaves the counts as they were, even when two copies race each other. The foreign keys
refuse an unknown policy, population or job, and the error then names it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError

from league.store.db import read_session, with_retry, write_connection
from league.store.errors import UnknownId
from league.store.models import Job, MatchResult, Policy, Population
from sim.errors import UserError


@dataclass(frozen=True)
class Side:
    """One side of a match: a policy, or a population played as the mixture ``weights``."""

    policy_id: int | None = None
    population_id: int | None = None
    weights: Sequence[float] | None = None

    def __post_init__(self) -> None:
        if (self.policy_id is None) == (self.population_id is None):
            raise UserError(f"a side is one policy or one population, got {self}")
        if self.policy_id is not None and self.weights is not None:
            raise UserError(f"a policy side takes no mixture weights, got {self}")


def idempotency_key(job_id: int, seed: int) -> str:
    return f"job:{job_id}:seed:{seed}"


def record_result(
    engine: Engine,
    side_a: Side,
    side_b: Side,
    *,
    seed: int,
    wins: int,
    draws: int,
    losses: int,
    fault_counts: Mapping[str, int] | None = None,
    job_id: int | None = None,
    run_id: int | None = None,
    key: str | None = None,
) -> bool:
    """Record side A's wins, draws and losses against side B over ``wins + draws + losses``
    episodes. The key defaults to ``idempotency_key(job_id, seed)``. Returns False (and changes
    nothing) when a result with that key was already recorded."""
    counts = {"wins": wins, "draws": draws, "losses": losses}
    for name, value in counts.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise UserError(f"{name} must be a non-negative integer, got {value!r}")
    faults = dict(fault_counts or {})
    for reason, value in faults.items():
        if not isinstance(reason, str) or not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise UserError(f"fault count {reason!r}: {value!r} must be a reason name and a non-negative integer")
    if key is None:
        if job_id is None:
            raise UserError("a result needs a job id (its key is the job id and seed) or an explicit key")
        key = idempotency_key(job_id, seed)
    row = {
        "idempotency_key": key,
        "job_id": job_id,
        "run_id": run_id,
        "seed": seed,
        "episodes": wins + draws + losses,
        "fault_counts": faults,
        **counts,
        **_side_columns("side_a", side_a),
        **_side_columns("side_b", side_b),
    }

    dialect = postgresql if engine.dialect.name == "postgresql" else sqlite
    statement = (
        dialect.insert(MatchResult)
        .values(**row)
        .on_conflict_do_nothing(index_elements=["idempotency_key"])
        .returning(MatchResult.id)
    )

    def attempt() -> bool:
        try:
            with write_connection(engine) as conn:
                return conn.execute(statement).scalar() is not None
        except IntegrityError:
            # The foreign keys refused it: say which id (checked only now, off the hot path).
            with read_session(engine) as session:
                _check_exists(session, Policy, "policy", [s.policy_id for s in (side_a, side_b)])
                _check_exists(session, Population, "population", [s.population_id for s in (side_a, side_b)])
                _check_exists(session, Job, "job", [job_id])
            raise

    return with_retry(attempt)


def _side_columns(prefix: str, side: Side) -> dict[str, object]:
    return {
        f"{prefix}_policy_id": side.policy_id,
        f"{prefix}_population_id": side.population_id,
        f"{prefix}_weights": list(side.weights) if side.weights is not None else None,
    }


def _check_exists(session: sa.orm.Session, model: type, what: str, ids: Sequence[int | None]) -> None:
    wanted = {i for i in ids if i is not None}
    if not wanted:
        return
    found = set(session.scalars(sa.select(model.id).where(model.id.in_(wanted))))
    if missing := wanted - found:
        raise UnknownId(what, missing)
