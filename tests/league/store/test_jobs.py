"""The job queue: claims never hand one job to two claimants; failures requeue, then fail."""

from __future__ import annotations

from datetime import timedelta

import pytest

from league.store.db import read_session, write_session
from league.store.errors import JobStateError, UnknownId
from league.store.jobs import claim, enqueue, fail, finish, heartbeat, requeue_stale
from league.store.models import Job, utcnow

CLAIMANTS = 8
JOBS = 240


def _enqueue(engine, count: int, kind: str = "play_matchup", **kwargs) -> list[int]:
    with write_session(engine) as session:
        return [enqueue(session, kind, {"k": k}, **kwargs).id for k in range(count)]


def test_claim_takes_the_highest_priority_then_oldest_and_only_the_kinds_asked(engine):
    low = _enqueue(engine, 2)
    (high,) = _enqueue(engine, 1, priority=5)
    (train,) = _enqueue(engine, 1, kind="train_skill", priority=9)
    assert claim(engine, "w1", kinds=["play_matchup"]).id == high
    job = claim(engine, "w1", kinds=["play_matchup"])
    assert (job.id, job.state, job.worker, job.attempts) == (low[0], "running", "w1", 1)
    assert job.claimed_at is not None
    assert claim(engine, "w2").id == train
    assert claim(engine, "w2").id == low[1]
    assert claim(engine, "w2") is None


def test_finish_by_its_worker_only(engine):
    _enqueue(engine, 1)
    job = claim(engine, "w1")
    with pytest.raises(JobStateError, match="only its running worker 'w2'"):
        finish(engine, job.id, "w2")
    heartbeat(engine, job.id, "w1", progress=0.5)
    done = finish(engine, job.id, "w1", result={"episodes": 500})
    assert (done.state, done.result, done.progress) == ("done", {"episodes": 500}, 1.0)
    with pytest.raises(JobStateError, match="is done"):
        finish(engine, job.id, "w1")
    with pytest.raises(UnknownId, match="unknown job id 999"):
        finish(engine, 999, "w1")


def test_failure_requeues_until_attempts_run_out(engine):
    _enqueue(engine, 1, max_attempts=2)
    first = claim(engine, "w1")
    assert fail(engine, first.id, "w1", "worker crashed").state == "queued"
    second = claim(engine, "w2")
    assert (second.id, second.attempts) == (first.id, 2)
    final = fail(engine, second.id, "w2", "again")
    assert (final.state, final.error) == ("failed", "again")
    assert claim(engine, "w3") is None


def test_stale_running_jobs_go_back_to_the_queue(engine):
    fresh_id, stale_id = _enqueue(engine, 2)
    claim(engine, "alive")
    claim(engine, "dead")
    with write_session(engine) as session:
        session.get(Job, stale_id).heartbeat_at = utcnow() - timedelta(minutes=10)
    assert requeue_stale(engine, timedelta(minutes=5)) == [stale_id]
    with read_session(engine) as session:
        assert session.get(Job, stale_id).state == "queued"
        assert session.get(Job, fresh_id).state == "running"


def test_a_stale_job_at_its_last_attempt_fails_with_the_reason(engine):
    """A job whose every attempt went silent is failed for good, saying so, not requeued forever."""
    with write_session(engine) as session:
        job_id = enqueue(session, "matchup", max_attempts=2).id
    for attempt in (1, 2):
        assert claim(engine, f"w{attempt}").id == job_id
        with write_session(engine) as session:
            session.get(Job, job_id).heartbeat_at = utcnow() - timedelta(minutes=10)
        assert requeue_stale(engine, timedelta(minutes=5)) == [job_id]
    with read_session(engine) as session:
        job = session.get(Job, job_id)
    assert job.state == "failed" and job.finished_at is not None and job.worker is None
    assert job.error == "no heartbeat from worker 'w2' for 300 s (attempt 2 of 2)"
    assert claim(engine, "w3") is None


def test_requeue_stale_takes_back_only_the_runs_jobs_it_is_asked_for(engine):
    from league.store.registry import create_run

    with write_session(engine) as session:
        runs = [create_run(session, name).id for name in ("mine", "theirs")]
        ids = [enqueue(session, "matchup", run_id=run).id for run in runs]
    for _ in ids:
        claim(engine, "w")
    with write_session(engine) as session:
        for job_id in ids:
            session.get(Job, job_id).heartbeat_at = utcnow() - timedelta(minutes=10)
    assert requeue_stale(engine, timedelta(minutes=5), run_id=runs[0]) == [ids[0]]
    with read_session(engine) as session:
        assert [session.get(Job, j).state for j in ids] == ["queued", "running"]


def _claim_all(url: str, worker: str) -> list[int]:
    from league.store.db import open_database

    engine = open_database(url)
    taken = []
    while (job := claim(engine, worker)) is not None:
        taken.append(job.id)
    engine.dispose()
    return taken


@pytest.mark.slow
def test_concurrent_claimants_never_get_the_same_job(engine, db_url, processes):
    ids = _enqueue(engine, JOBS)
    taken = processes.starmap(_claim_all, [(db_url, f"w{k}") for k in range(CLAIMANTS)])
    flat = [job_id for batch in taken for job_id in batch]
    assert len(flat) == len(set(flat)) == JOBS
    assert sorted(flat) == ids
    with read_session(engine) as session:
        jobs = session.query(Job).all()
        assert all(j.state == "running" and j.attempts == 1 for j in jobs)
        by_worker = {j.id: j.worker for j in jobs}
    assert all(by_worker[job_id] == f"w{k}" for k, batch in enumerate(taken) for job_id in batch)


def test_a_heartbeat_carries_the_pace_and_keeps_what_it_does_not_name(engine):
    _enqueue(engine, 1)
    job = claim(engine, "w1")
    heartbeat(engine, job.id, "w1", progress=0.25, steps=51_200, steps_per_s=3803.2249, eta_s=40.4)
    heartbeat(engine, job.id, "w1", progress=1.5)  # a fraction over 1 is held at 1; the pace stays as it was
    with read_session(engine) as session:
        row = session.get(Job, job.id)
        assert (row.progress, row.steps, row.steps_per_s, row.eta_s) == (1.0, 51_200, 3803.22, 40.4)


def test_a_run_s_stale_limit_is_its_jobs_stale_s_else_the_default():
    from league.store.jobs import DEFAULT_STALE_S, stale_after

    assert stale_after({"jobs": {"stale_s": 90}}) == 90.0
    for config in (None, {}, {"jobs": {}}, {"jobs": {"stale_s": "soon"}}, {"jobs": {"stale_s": True}},
                   {"jobs": {"stale_s": -1}}, {"experiment": {}}):
        assert stale_after(config) == DEFAULT_STALE_S
