"""Evaluation requests from outside a run (the API, a script): checked, then queued as jobs of
the kinds and payloads the Coordinator plays (``league.running.coordinator``: ``matchup`` reads ``a``,
``b``, ``episodes`` and ``seed``; ``nash_average`` averages the run's population).

A job is queued under the run of what it names, since a Coordinator claims its own run's jobs.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from league.store.jobs import enqueue
from league.store.models import Job
from league.store.registry import get_policies, get_population
from sim.errors import UserError

MATCHUP_JOB = "matchup"
NASH_AVERAGE_JOB = "nash_average"
REQUEST_PRIORITY = 10  # a person is waiting for it: ahead of the run's own routine work


def request_matchup(session: Session, a: int, b: int, episodes: int, seed: int = 0) -> Job:
    """Queue ``episodes`` games of policy ``a`` against policy ``b`` (both of one run)."""
    if episodes < 1:
        raise UserError(f"episodes must be at least 1, got {episodes}")
    if a == b:
        raise UserError(f"a matchup needs two different policies, got {a} twice")
    policy_a, policy_b = get_policies(session, [a, b])
    if policy_a.run_id != policy_b.run_id:
        raise UserError(
            f"policies {a} and {b} belong to runs {policy_a.run_id} and {policy_b.run_id}; a matchup is within one run"
        )
    payload = {"a": a, "b": b, "episodes": episodes, "seed": seed}
    return enqueue(session, MATCHUP_JOB, payload, run_id=policy_a.run_id, priority=REQUEST_PRIORITY)


def request_nash_average(session: Session, population_id: int) -> Job:
    """Queue a Nash averaging of the population: its members' max-entropy Nash mixture and the
    population's result against it."""
    population = get_population(session, population_id)
    payload = {"population_id": population_id}
    return enqueue(session, NASH_AVERAGE_JOB, payload, run_id=population.run_id, priority=REQUEST_PRIORITY)
