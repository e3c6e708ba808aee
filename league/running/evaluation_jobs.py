"""Evaluation jobs: a matchup played on one worker, its counts recorded once (keyed by job and
seed) with its replays, and a Nash average of a population's members. Each function takes the
Coordinator `c` and changes its state."""

from __future__ import annotations

from typing import Any

from league.evaluation.nash_averaging import evaluate
from league.running.replays import matchup_replay, register_replay
from league.store import jobs, registry
from league.store.db import read_session
from league.store.models import Job
from league.store.results import Side, record_result
from sim.errors import UserError


def start_matchup(c: Any, job: Job) -> None:
    k = c.idle.pop()
    p = job.payload
    replay = matchup_replay(c.config, c.artifacts, job.id, p["a"], p["b"])
    ref = c.workers[k].play.remote(c.side(p["a"]), [1.0], c.side(p["b"]), [1.0], p["episodes"], p["seed"], replay)
    c.pending[ref] = ("matchup", k, job.id)
    c.matchups[job.id] = p


def matchup_done(c: Any, worker: int, job_id: int, out: dict[str, Any]) -> None:
    p = c.matchups.pop(job_id)
    c.idle.add(worker)
    record_result(c.engine, Side(p["a"]), Side(p["b"]), seed=p["seed"], wins=out["wins"], draws=out["draws"],
                  losses=out["losses"], fault_counts=out["fault_counts"], job_id=job_id, run_id=c.run_id)
    for logged in out.get("replays", []):
        meta = logged["meta"]
        register_replay(c.engine, logged["path"], c.artifacts, metadata=meta,
                        duration_s=float(meta.get("time_s", 0.0)), run_id=c.run_id, job_id=job_id)
    jobs.finish(c.engine, job_id, c.name, {k: out[k] for k in ("wins", "draws", "losses", "env_steps")})
    c.env_steps += out["env_steps"]
    c.episodes += out["episodes"]
    c.completed += 1


def nash_average(c: Any, job: Job) -> None:
    """Nash-average a population's members (the payload's, as `league.running.requests` queues it)."""
    population_id = int(job.payload.get("population_id", c.population_id))
    try:
        with read_session(c.engine) as s:
            members = registry.member_ids(s, registry.get_population(s, population_id).id)
        result = evaluate(c.engine, members, [population_id], run_id=c.run_id, job_id=job.id)
    except UserError as exc:
        jobs.fail(c.engine, job.id, c.name, str(exc))
        return
    jobs.finish(c.engine, job.id, c.name, {"nash_evaluation_id": result.id, "weights": result.weights})
    c.completed += 1
