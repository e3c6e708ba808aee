"""The job queue in the database: enqueue, claim, heartbeat, finish, fail, requeue.

A job is claimed so that two workers never get the same one: on PostgreSQL the candidate row is
locked with ``SELECT ... FOR UPDATE SKIP LOCKED`` (concurrent claimants skip to the next job);
on SQLite the claim's transaction holds the write lock from its start (``BEGIN IMMEDIATE``).
Either way the state change is a conditional ``UPDATE ... WHERE state = 'queued'`` whose row
count says whether this claimant won. Each transition is one transaction of its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime, timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from league.store.db import with_retry, write_session
from league.store.errors import JobStateError, UnknownId
from league.store.models import Job, utcnow


def enqueue(
    session: Session,
    kind: str,
    payload: dict[str, Any] | None = None,
    *,
    run_id: int | None = None,
    priority: int = 0,
    max_attempts: int = 3,
) -> Job:
    """Add a queued job inside the caller's transaction (higher ``priority`` is claimed first)."""
    if max_attempts < 1:
        raise JobStateError(f"max_attempts must be at least 1, got {max_attempts}")
    job = Job(kind=kind, payload=payload or {}, run_id=run_id, priority=priority, max_attempts=max_attempts)
    session.add(job)
    session.flush()
    return job


def claim(engine: Engine, worker: str, kinds: Sequence[str] | None = None) -> Job | None:
    """Hand the next queued job (of one of ``kinds``, if given) to ``worker``; None if none."""

    def attempt() -> Job | None:
        with write_session(engine) as session:
            while True:
                candidate = (
                    sa.select(Job.id)
                    .where(Job.state == "queued")
                    .order_by(Job.priority.desc(), Job.id)
                    .limit(1)
                )
                if kinds is not None:
                    candidate = candidate.where(Job.kind.in_(list(kinds)))
                if session.bind.dialect.name == "postgresql":
                    candidate = candidate.with_for_update(skip_locked=True)
                job_id = session.scalar(candidate)
                if job_id is None:
                    return None
                now = utcnow()
                taken = session.execute(
                    sa.update(Job)
                    .where(Job.id == job_id, Job.state == "queued")
                    .values(
                        state="running",
                        worker=worker,
                        attempts=Job.attempts + 1,
                        claimed_at=now,
                        heartbeat_at=now,
                    )
                    .execution_options(synchronize_session=False)
                )
                if taken.rowcount == 1:
                    return session.get(Job, job_id, populate_existing=True)

    return with_retry(attempt)


def heartbeat(engine: Engine, job_id: int, worker: str, progress: float | None = None, steps: int | None = None,
              steps_per_s: float | None = None, eta_s: float | None = None) -> Job:
    """Say the job is alive (and how far along, 0..1; its environment steps so far, their recent
    rate and the seconds it expects still to need, where it knows them); the owner only."""
    values: dict[str, Any] = {"heartbeat_at": utcnow()}
    if progress is not None:
        values["progress"] = min(max(float(progress), 0.0), 1.0)
    for key, value in (("steps", steps), ("steps_per_s", steps_per_s), ("eta_s", eta_s)):
        if value is not None:
            values[key] = int(value) if key == "steps" else round(float(value), 2)
    return _transition(engine, job_id, worker, values)


def finish(engine: Engine, job_id: int, worker: str, result: dict[str, Any] | None = None) -> Job:
    """Mark a running job done by its owner."""
    now = utcnow()
    return _transition(
        engine, job_id, worker, {"state": "done", "result": result, "progress": 1.0, "finished_at": now}
    )


def fail(engine: Engine, job_id: int, worker: str, error: str) -> Job:
    """Record a failure: back to the queue while attempts remain, else ``failed`` for good."""

    def attempt() -> Job:
        with write_session(engine) as session:
            job = _owned(session, job_id, worker)
            _give_back(job, error)
            return job

    return with_retry(attempt)


DEFAULT_STALE_S = 60.0  # a run's `[jobs] stale_s` when its config names none


def stale_after(run_config: Any) -> float:
    """Seconds without a heartbeat after which a run's running job is dead: its `[jobs] stale_s`."""
    section = run_config.get("jobs") if isinstance(run_config, dict) else None
    value = section.get("stale_s") if isinstance(section, dict) else None
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) and value > 0 \
        else DEFAULT_STALE_S


def last_sign_of_life(job: Job) -> datetime:
    """When the job last said it was alive: its heartbeat, else its claim, else its creation."""
    return job.heartbeat_at or job.claimed_at or job.created_at


def requeue_stale(engine: Engine, older_than: timedelta, now: datetime | None = None,
                  run_id: int | None = None) -> list[int]:
    """Take back running jobs (of run ``run_id``, if given) whose last heartbeat is older than
    ``older_than``: their worker is dead or hung. Each goes back to the queue, its attempt counted,
    or, at its last attempt, fails for good with the reason. Returns their ids."""
    cutoff = (now or utcnow()) - older_than

    def attempt() -> list[int]:
        with write_session(engine) as session:
            query = sa.select(Job).where(Job.state == "running", Job.heartbeat_at < cutoff).order_by(Job.id)
            if run_id is not None:
                query = query.where(Job.run_id == run_id)
            if session.bind.dialect.name == "postgresql":
                query = query.with_for_update(skip_locked=True)
            stale = list(session.scalars(query))
            for job in stale:
                _give_back(job, f"no heartbeat from worker {job.worker!r} for {older_than.total_seconds():g} s "
                                f"(attempt {job.attempts} of {job.max_attempts})")
            return [job.id for job in stale]

    return with_retry(attempt)


def _give_back(job: Job, error: str) -> None:
    """A running job's worker let it go (it failed, or fell silent): back to the queue with the
    reason, or failed for good at its last attempt."""
    job.error, job.worker = error, None
    if job.attempts < job.max_attempts:
        job.state = "queued"
    else:
        job.state, job.finished_at = "failed", utcnow()


def _transition(engine: Engine, job_id: int, worker: str, values: dict[str, Any]) -> Job:
    def attempt() -> Job:
        with write_session(engine) as session:
            job = _owned(session, job_id, worker)
            for key, value in values.items():
                setattr(job, key, value)
            return job

    return with_retry(attempt)


def _owned(session: Session, job_id: int, worker: str) -> Job:
    job = session.get(Job, job_id, with_for_update=session.bind.dialect.name == "postgresql")
    if job is None:
        raise UnknownId("job", [job_id])
    if job.state != "running" or job.worker != worker:
        raise JobStateError(
            f"job {job_id} is {job.state} (worker {job.worker!r}); only its running worker "
            f"{worker!r} may change it"
        )
    return job
