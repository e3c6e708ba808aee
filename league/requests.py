"""Evaluation requests from outside a run (the API, a script): checked, then queued as jobs.

The Coordinator picks these jobs up like any other (``league.jobs.claim`` with these kinds).
A request names what to evaluate; everything it names must exist when it is queued.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy.orm import Session

from league.jobs import enqueue
from league.models import Job
from league.registry import get_policies, get_population, get_run
from league.solvers import get_solver
from sim.errors import UserError

MATCHUP_JOB = "play_matchup"
NASH_EVALUATION_JOB = "nash_average"
REQUEST_PRIORITY = 10  # a person is waiting for it: ahead of the run's own routine work


@dataclass(frozen=True)
class SideRequest:
    """One side of a requested matchup: a policy, or a population played as its meta-strategy."""

    policy_id: int | None = None
    population_id: int | None = None

    def __post_init__(self) -> None:
        if (self.policy_id is None) == (self.population_id is None):
            raise UserError(f"a side names exactly one of policy_id and population_id, got {self}")

    def check(self, session: Session) -> None:
        if self.policy_id is not None:
            get_policies(session, [self.policy_id])
        else:
            get_population(session, self.population_id)

    def payload(self) -> dict[str, int | None]:
        return {"policy_id": self.policy_id, "population_id": self.population_id}


def request_matchup(
    session: Session, side_a: SideRequest, side_b: SideRequest, episodes: int, *, run_id: int | None = None
) -> Job:
    """Queue ``episodes`` games of side A against side B (played from both seatings)."""
    if episodes < 1:
        raise UserError(f"episodes must be at least 1, got {episodes}")
    if run_id is not None:
        get_run(session, run_id)
    side_a.check(session)
    side_b.check(session)
    payload = {"side_a": side_a.payload(), "side_b": side_b.payload(), "episodes": episodes}
    return enqueue(session, MATCHUP_JOB, payload, run_id=run_id, priority=REQUEST_PRIORITY)


def request_nash_evaluation(
    session: Session,
    policy_ids: Sequence[int],
    population_ids: Sequence[int],
    *,
    episodes_per_pair: int,
    solver: str = "maxent_nash",
    run_id: int | None = None,
) -> Job:
    """Queue a Nash averaging over ``policy_ids`` (playing the pairs it lacks), then each
    population's result against the equilibrium mixture."""
    if len(policy_ids) < 2:
        raise UserError(f"Nash averaging needs at least 2 policies, got {list(policy_ids)}")
    if len(set(policy_ids)) != len(policy_ids):
        raise UserError(f"policy ids repeat in {list(policy_ids)}")
    if episodes_per_pair < 1:
        raise UserError(f"episodes_per_pair must be at least 1, got {episodes_per_pair}")
    get_solver(solver)
    if run_id is not None:
        get_run(session, run_id)
    get_policies(session, list(policy_ids))
    for population_id in population_ids:
        get_population(session, population_id)
    payload = {
        "policy_ids": list(policy_ids),
        "population_ids": list(population_ids),
        "episodes_per_pair": episodes_per_pair,
        "solver": solver,
    }
    return enqueue(session, NASH_EVALUATION_JOB, payload, run_id=run_id, priority=REQUEST_PRIORITY)
