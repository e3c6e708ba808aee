"""Jobs (matchups and other work) by state with progress, recorded match results, Nash-averaging
and exploitability evaluations, and the token-guarded requests that queue new evaluations."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Query, Response

from api.alive import jobs_out
from api.auth import TokenRoute
from api.deps import EngineDep
from api.pagination import Cursor, Limit, each, fetch_page
from api.params import IdPath, NameFilter, RunFilter
from api.schemas import (
    ID_MAX,
    ExploitabilityEvaluationOut,
    JobAccepted,
    JobOut,
    JobState,
    MatchResultOut,
    MatchupOut,
    MatchupRequest,
    NashEvaluationOut,
    NashEvaluationRequest,
    Page,
    SideOut,
)
from league.evaluation.matrix import MatchCounts
from league.evaluation.outcomes import flip, point_ends, side_summary
from league.running.requests import request_matchup, request_nash_average
from league.store.db import read_session, with_retry, write_session
from league.store.errors import UserError
from league.store.models import ExploitabilityEvaluation, Job, MatchResult, NashEvaluation, Policy, Population
from league.store.registry import get_row

router = APIRouter()
writes = APIRouter(route_class=TokenRoute)  # the token is checked before the body is read


@router.get("/jobs", response_model=Page[JobOut], tags=["jobs"])
def list_jobs(
    engine: EngineDep,
    limit: Limit = 50,
    cursor: Cursor = None,
    state: Annotated[list[JobState] | None, Query(description="one or more states (repeat the parameter)")] = None,
    kind: NameFilter = None,
    run_id: RunFilter = None,
) -> Page[JobOut]:
    """Jobs newest first, with their progress (0..1), steps, steps per second and seconds left where
    their kind tells them, and whether a running one is silent for longer than its run allows."""
    statement = sa.select(Job)
    if state:
        statement = statement.where(Job.state.in_(state))
    if kind is not None:
        statement = statement.where(Job.kind == kind)
    if run_id is not None:
        statement = statement.where(Job.run_id == run_id)
    with read_session(engine) as session:
        return fetch_page(session, statement, Job.id, limit, cursor, lambda rows: jobs_out(session, rows))


@router.get("/jobs/{job_id}", response_model=JobOut, tags=["jobs"])
def show_job(engine: EngineDep, job_id: IdPath) -> JobOut:
    with read_session(engine) as session:
        return jobs_out(session, [get_row(session, Job, job_id, "job")])[0]


def _results_out(session: sa.orm.Session, rows: Sequence[MatchResult]) -> list[MatchResultOut]:
    policy_ids = {i for r in rows for i in (r.side_a_policy_id, r.side_b_policy_id) if i is not None}
    population_ids = {i for r in rows for i in (r.side_a_population_id, r.side_b_population_id) if i is not None}
    policies = dict(session.execute(sa.select(Policy.id, Policy.name).where(Policy.id.in_(policy_ids))).all())
    populations = dict(
        session.execute(sa.select(Population.id, Population.name).where(Population.id.in_(population_ids))).all()
    )

    def side(policy_id: int | None, population_id: int | None, weights: list[float] | None) -> SideOut:
        name = policies[policy_id] if policy_id is not None else populations[population_id]
        return SideOut(policy_id=policy_id, population_id=population_id, name=name, weights=weights)

    return [
        MatchResultOut(
            id=r.id,
            run_id=r.run_id,
            job_id=r.job_id,
            side_a=side(r.side_a_policy_id, r.side_a_population_id, r.side_a_weights),
            side_b=side(r.side_b_policy_id, r.side_b_population_id, r.side_b_weights),
            seed=r.seed,
            episodes=r.episodes,
            wins=r.wins,
            draws=r.draws,
            losses=r.losses,
            fault_counts=r.fault_counts,
            **_scored(r.wins, r.draws, r.losses, r.fault_counts),
            created_at=r.created_at,
        )
        for r in rows
    ]


def _scored(wins: int, draws: int, losses: int, fault_counts: dict[str, int]) -> dict:
    rates = side_summary(wins, draws, losses)
    return {**{k: rates[k] for k in ("win_rate", "ci95", "decisive_rate", "decisive_ci95")},
            "point_ends": point_ends(fault_counts)}


@router.get("/results", response_model=Page[MatchResultOut], tags=["jobs"])
def list_results(
    engine: EngineDep,
    limit: Limit = 50,
    cursor: Cursor = None,
    run_id: RunFilter = None,
    policy_id: Annotated[
        int | None, Query(ge=1, le=ID_MAX, description="results with this policy on either side")
    ] = None,
) -> Page[MatchResultOut]:
    """Recorded match results, newest first, from side A's point of view."""
    statement = sa.select(MatchResult)
    if run_id is not None:
        statement = statement.where(MatchResult.run_id == run_id)
    if policy_id is not None:
        statement = statement.where(
            sa.or_(MatchResult.side_a_policy_id == policy_id, MatchResult.side_b_policy_id == policy_id)
        )
    with read_session(engine) as session:
        return fetch_page(session, statement, MatchResult.id, limit, cursor, lambda rows: _results_out(session, rows))


@router.get("/matchup", response_model=MatchupOut, tags=["jobs"])
def show_matchup(
    engine: EngineDep,
    a: Annotated[int, Query(ge=1, le=ID_MAX, description="policy A's id")],
    b: Annotated[int, Query(ge=1, le=ID_MAX, description="policy B's id")],
) -> MatchupOut:
    """Every result recorded between policies A and B (either seating, every seed), from A's point
    of view: W/D/L, draws as half and decisive with their 95% intervals, how the points ended."""
    if a == b:
        raise UserError(f"a matchup takes two policies; a = b = {a}")
    with read_session(engine) as session:
        sides = {pid: get_row(session, Policy, pid, "policy") for pid in (a, b)}
        rows = session.scalars(sa.select(MatchResult).where(
            sa.or_(sa.and_(MatchResult.side_a_policy_id == a, MatchResult.side_b_policy_id == b),
                   sa.and_(MatchResult.side_a_policy_id == b, MatchResult.side_b_policy_id == a)))).all()
        counts = MatchCounts.from_results(  # both seatings merged, from A's point of view: row 0
            [a, b], [(r.side_a_policy_id, r.side_b_policy_id, r.wins, r.draws, r.losses) for r in rows])
        wins, draws, losses = (int(m[0, 1]) for m in (counts.wins, counts.draws, counts.losses))
        faults = sum((Counter(r.fault_counts if r.side_a_policy_id == a else flip(r.fault_counts)) for r in rows),
                     Counter())
        return MatchupOut(
            a=SideOut(policy_id=a, population_id=None, name=sides[a].name, weights=None),
            b=SideOut(policy_id=b, population_id=None, name=sides[b].name, weights=None),
            results=len(rows), episodes=wins + draws + losses, wins=wins, draws=draws, losses=losses,
            **_scored(wins, draws, losses, faults))


@router.get("/nash-evaluations", response_model=Page[NashEvaluationOut], tags=["nash averaging"])
def list_nash_evaluations(
    engine: EngineDep, limit: Limit = 20, cursor: Cursor = None, run_id: RunFilter = None
) -> Page[NashEvaluationOut]:
    """Nash-averaging evaluations: the policy set, its payoff matrix, the max-entropy Nash weights,
    and each population's result against that mixture."""
    statement = sa.select(NashEvaluation)
    if run_id is not None:
        statement = statement.where(NashEvaluation.run_id == run_id)
    with read_session(engine) as session:
        return fetch_page(
            session,
            statement,
            NashEvaluation.id,
            limit,
            cursor,
            each(NashEvaluationOut),
        )


@router.get("/nash-evaluations/{evaluation_id}", response_model=NashEvaluationOut, tags=["nash averaging"])
def show_nash_evaluation(engine: EngineDep, evaluation_id: IdPath) -> NashEvaluationOut:
    with read_session(engine) as session:
        return NashEvaluationOut.model_validate(get_row(session, NashEvaluation, evaluation_id, "Nash evaluation"))


@router.get("/exploitability-evaluations", response_model=Page[ExploitabilityEvaluationOut], tags=["exploitability"])
def list_exploitability_evaluations(
    engine: EngineDep, limit: Limit = 20, cursor: Cursor = None, run_id: RunFilter = None
) -> Page[ExploitabilityEvaluationOut]:
    """Exploitability evaluations: exploiters of each kind trained against a fixed target, their
    results against it by seed and over seeds, and the target's mirror match (rally figures)."""
    statement = sa.select(ExploitabilityEvaluation)
    if run_id is not None:
        statement = statement.where(ExploitabilityEvaluation.run_id == run_id)
    with read_session(engine) as session:
        return fetch_page(session, statement, ExploitabilityEvaluation.id, limit, cursor,
                          each(ExploitabilityEvaluationOut))


@router.get("/exploitability-evaluations/{evaluation_id}", response_model=ExploitabilityEvaluationOut,
            tags=["exploitability"])
def show_exploitability_evaluation(engine: EngineDep, evaluation_id: IdPath) -> ExploitabilityEvaluationOut:
    with read_session(engine) as session:
        return ExploitabilityEvaluationOut.model_validate(
            get_row(session, ExploitabilityEvaluation, evaluation_id, "exploitability evaluation"))


def _accepted(job: Job, response: Response) -> JobAccepted:
    url = f"/jobs/{job.id}"
    response.headers["Location"] = url
    return JobAccepted(job_id=job.id, kind=job.kind, state=job.state, url=url)


@writes.post("/nash-evaluations", status_code=202, response_model=JobAccepted, tags=["nash averaging"])
def request_nash(engine: EngineDep, request: NashEvaluationRequest, response: Response) -> JobAccepted:
    """Queue a Nash averaging of the population (a ``nash_average`` job of its run, played by the
    run's Coordinator); answers with the job to watch."""

    def attempt() -> JobAccepted:
        with write_session(engine) as session:
            return _accepted(request_nash_average(session, request.population_id), response)

    return with_retry(attempt)


@writes.post("/matchups", status_code=202, response_model=JobAccepted, tags=["jobs"])
def request_match(engine: EngineDep, request: MatchupRequest, response: Response) -> JobAccepted:
    """Queue a matchup evaluation: ``episodes`` games of policy ``a`` against policy ``b`` (a
    ``matchup`` job of their run); answers with the job to watch."""

    def attempt() -> JobAccepted:
        with write_session(engine) as session:
            job = request_matchup(session, request.a, request.b, request.episodes, request.seed)
            return _accepted(job, response)

    return with_retry(attempt)
