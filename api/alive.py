"""Which jobs and runs are alive: a running job silent for longer than its run's `[jobs] stale_s`
(`league.store.jobs.stale_after`) is dead, and so is a running run whose jobs have all been
silent that long. The answers carry the age of the last sign of life, so a page can say so."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Session

from api.schemas import JobOut, RunOut, as_utc
from league.store.jobs import last_sign_of_life, stale_after
from league.store.models import Job, Run, utcnow


def _age_s(moment: datetime, now: datetime) -> float:
    return (now - as_utc(moment)).total_seconds()


def _limits(session: Session, run_ids: set[int]) -> dict[int, float]:
    configs = session.execute(sa.select(Run.id, Run.config).where(Run.id.in_(run_ids))).all() if run_ids else []
    return {run_id: stale_after(config) for run_id, config in configs}


def jobs_out(session: Session, rows: Sequence[Job]) -> list[JobOut]:
    now, limits = utcnow(), _limits(session, {j.run_id for j in rows if j.run_id is not None})
    out = []
    for job in rows:
        item = JobOut.model_validate(job)
        if job.state == "running":
            age = _age_s(last_sign_of_life(job), now)
            item.heartbeat_age_s = round(age, 1)
            item.stale = age > limits.get(job.run_id, stale_after(None))
        out.append(item)
    return out


def runs_out(session: Session, rows: Sequence[Run]) -> list[RunOut]:
    now, ids = utcnow(), [r.id for r in rows]
    alive = sa.func.coalesce(Job.heartbeat_at, Job.claimed_at, Job.created_at)
    latest = dict(session.execute(sa.select(Job.run_id, sa.func.max(alive)).where(Job.run_id.in_(ids))
                                  .group_by(Job.run_id)).all()) if ids else {}
    out = []
    for run in rows:
        item = RunOut.model_validate(run)
        last = latest.get(run.id)
        item.last_heartbeat_at = None if last is None else as_utc(last)
        since = last or run.created_at
        item.stale = run.status == "running" and _age_s(since, now) > stale_after(run.config)
        out.append(item)
    return out
