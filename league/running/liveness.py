"""Whether the workers are alive, and what happens to the jobs of those that are not.

Each heartbeat a liveness check (`load`, in the workers' liveness group) goes to every worker;
the jobs whose workers all answered are heartbeated in the database, and a job silent for
`jobs.stale_s` is taken back: its tasks dropped, its silent workers restarted. A job whose task
failed is abandoned the same way, and a worker that failed is probed until it answers, only
then taking jobs again. Each function takes the Coordinator `c` and changes its state.
"""

from __future__ import annotations

import time
from datetime import timedelta
from typing import Any

import ray

from league.running import refinement, training_jobs
from league.store import jobs
from workers.rollout_worker import LIVENESS

PROBE_EVERY_S = 1.0  # how often to ask a failed worker whether it is back


def heartbeat(c: Any) -> None:
    """Heartbeat the jobs whose workers all answered their last liveness check, and take back
    those that stayed silent for `jobs.stale_s` (a dead or hung worker: it is restarted)."""
    if time.monotonic() - c.last_heartbeat < c.config.jobs.heartbeat_s:
        return
    c.last_heartbeat = time.monotonic()
    alive = answered_liveness(c)
    live = {j: {k} for what, k, j in c.pending.values() if what in ("matchup", "refine")}
    paces = {}  # what each job's heartbeat carries of how far it is (a matchup's is told at its end)
    if c.training is not None:
        live[c.training.job_id] = set(range(len(c.workers)))
        paces[c.training.job_id] = training_jobs.job_pace(c, c.training)
    if c.refining is not None:
        paces[c.refining["job_id"]] = refinement.refine_pace(c)
    for job_id, workers in live.items():
        if workers <= alive:
            jobs.heartbeat(c.engine, job_id, c.name, **paces.get(job_id, {}))
    for job_id in jobs.requeue_stale(c.engine, timedelta(seconds=c.config.jobs.stale_s), run_id=c.run_id):
        take_back(c, job_id, live.get(job_id, set()) - alive)


def answered_liveness(c: Any) -> set[int]:
    """The workers that answered their last liveness check; a new one goes to each of them and
    to every worker without one out."""
    out = list(c.liveness.values())
    ready = set(ray.wait(out, num_returns=len(out), timeout=0)[0]) if out else set()
    alive = {k for k, ref in c.liveness.items() if ref in ready}
    for k, worker in enumerate(c.workers):
        if k in alive or k not in c.liveness:
            c.liveness[k] = worker.load.options(concurrency_group=LIVENESS).remote()
    return alive


def take_back(c: Any, job_id: int, silent: set[int]) -> None:
    """A job of ours that `league.store.jobs.requeue_stale` took back: its tasks are dropped and its
    silent workers restarted (each is idle again once it answers)."""
    refs = [ref for ref, (_, _, j) in c.pending.items() if j == job_id]
    if not refs:
        return
    what, worker, _ = c.pending[refs[0]]
    for ref in refs:
        del c.pending[ref]
    for k in silent:
        ray.kill(c.workers[k], no_restart=False)
        c.liveness.pop(k, None)
    abandon(c, what, worker, job_id)


def probe(c: Any, worker: int) -> None:
    """Take a worker back once it answers: after a failure it may be restarting, and a job
    handed to it meanwhile would fail again and spend an attempt for nothing."""
    c.pending[c.workers[worker].load.remote()] = ("probe", worker, None)


def probe_due(c: Any) -> None:
    for worker, when in list(c.reprobe.items()):
        if time.monotonic() >= when:
            del c.reprobe[worker]
            probe(c, worker)


def failed(c: Any, what: str, worker: int | None, job_id: int | None, exc: Exception) -> None:
    cause = getattr(exc, "cause", None) or exc
    error = f"{type(cause).__name__}: {cause}"
    if what == "probe":
        c.reprobe[worker] = time.monotonic() + PROBE_EVERY_S
        return
    gone = abandon(c, what, worker, job_id)
    if gone is not None:
        jobs.fail(c.engine, gone, c.name, error)


def abandon(c: Any, what: str, worker: int | None, job_id: int | None) -> int | None:
    """Forget a job in flight whose task failed or which was taken back; returns its id (None
    when a training job was already abandoned through another of its tasks)."""
    if what in ("matchup", "refine"):
        c.matchups.pop(job_id, None)
        if what == "refine":
            c.refining = None
        probe(c, worker)
        return job_id
    training = c.training
    if training is None or (job_id is not None and job_id != training.job_id):
        return None  # the training already failed through another of its tasks, or finished before it
    c.training = None
    if training.writer is not None:
        training.writer.close()
    for ref in [r for r, (kind, _, _) in c.pending.items() if kind in ("collect", "update")]:
        c.pending.pop(ref)
    ray.kill(training.learner, no_restart=True)  # whatever state it is in: the next job gets a fresh one
    c.learner = None
    for k in range(len(c.workers)):  # each comes back when it answers (after its last collect)
        probe(c, k)
    return training.job_id
