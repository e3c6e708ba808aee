"""Read routes for what a run has built: runs, policies and their lineage, populations with their
members and current meta-strategy, meta-strategies by iteration, and the skill pool."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Query
from sqlalchemy.orm import Session, selectinload

from api.alive import runs_out
from api.deps import EngineDep
from api.pagination import Cursor, Limit, each, fetch_page
from api.params import IdPath, NameFilter, RunFilter
from api.schemas import (
    ID_MAX,
    CurrentStrategy,
    MemberOut,
    MetaStrategyOut,
    Page,
    PolicyDetail,
    PolicyKind,
    PolicyOut,
    PolicyRef,
    PopulationOut,
    RunOut,
    RunStatus,
    SkillPoolVersionOut,
)
from league.store.db import read_session
from league.store.models import MetaStrategy, Policy, Population, PopulationMember, Run, SkillPoolVersion
from league.store.registry import get_population, get_run, latest_meta_strategy, lineage

router = APIRouter()


@router.get("/runs", response_model=Page[RunOut], tags=["runs"])
def list_runs(
    engine: EngineDep, limit: Limit = 20, cursor: Cursor = None, status: RunStatus | None = None
) -> Page[RunOut]:
    statement = sa.select(Run)
    if status is not None:
        statement = statement.where(Run.status == status)
    with read_session(engine) as session:
        return fetch_page(session, statement, Run.id, limit, cursor, lambda rows: runs_out(session, rows))


@router.get("/runs/{run_id}", response_model=RunOut, tags=["runs"])
def show_run(engine: EngineDep, run_id: IdPath) -> RunOut:
    with read_session(engine) as session:
        return runs_out(session, [get_run(session, run_id)])[0]


@router.get("/runs/{run_id}/skill-pool", response_model=Page[SkillPoolVersionOut], tags=["runs"])
def list_skill_pool_versions(
    engine: EngineDep, run_id: IdPath, limit: Limit = 20, cursor: Cursor = None
) -> Page[SkillPoolVersionOut]:
    """The run's skill pool versions, newest first, each with every (role, option) it fills."""
    with read_session(engine) as session:
        get_run(session, run_id)
        statement = (
            sa.select(SkillPoolVersion)
            .where(SkillPoolVersion.run_id == run_id)
            .options(selectinload(SkillPoolVersion.entries))
        )
        return fetch_page(
            session,
            statement,
            SkillPoolVersion.version,
            limit,
            cursor,
            each(SkillPoolVersionOut),
        )


@router.get("/policies", response_model=Page[PolicyOut], tags=["policies"])
def list_policies(
    engine: EngineDep,
    limit: Limit = 50,
    cursor: Cursor = None,
    run_id: RunFilter = None,
    kind: PolicyKind | None = None,
    stage: Annotated[int | None, Query(ge=0, le=100)] = None,
    role: NameFilter = None,
    skill: NameFilter = None,
) -> Page[PolicyOut]:
    statement = sa.select(Policy)
    for column, value in (
        (Policy.run_id, run_id),
        (Policy.kind, kind),
        (Policy.stage, stage),
        (Policy.role, role),
        (Policy.skill, skill),
    ):
        if value is not None:
            statement = statement.where(column == value)
    with read_session(engine) as session:
        return fetch_page(session, statement, Policy.id, limit, cursor, each(PolicyOut))


@router.get("/policies/{policy_id}", response_model=PolicyDetail, tags=["policies"])
def show_policy(engine: EngineDep, policy_id: IdPath) -> PolicyDetail:
    """A policy and its lineage: the policies it was trained from, parent first."""
    with read_session(engine) as session:
        policy, *ancestors = lineage(session, policy_id)
        return PolicyDetail(
            **PolicyOut.model_validate(policy).model_dump(),
            lineage=[PolicyRef.model_validate(p) for p in ancestors],
        )


def _population_out(session: Session, populations: Sequence[Population]) -> list[PopulationOut]:
    """Populations with members named and weighted by each one's latest meta-strategy."""
    ids = [p.id for p in populations]
    members = session.execute(
        sa.select(PopulationMember.population_id, PopulationMember.position, Policy.id, Policy.name)
        .join(Policy, Policy.id == PopulationMember.policy_id)
        .where(PopulationMember.population_id.in_(ids))
        .order_by(PopulationMember.population_id, PopulationMember.position)
    ).all()
    out = []
    for population in populations:
        strategy = latest_meta_strategy(session, population.id)
        weights = dict(zip(strategy.policy_ids, strategy.weights, strict=True)) if strategy else {}
        out.append(
            PopulationOut(
                id=population.id,
                run_id=population.run_id,
                name=population.name,
                solver=population.solver,
                created_at=population.created_at,
                members=[
                    MemberOut(position=pos, policy_id=pid, policy_name=name, weight=weights.get(pid))
                    for pop_id, pos, pid, name in members
                    if pop_id == population.id
                ],
                meta_strategy=CurrentStrategy(
                    iteration=strategy.iteration, solver=strategy.solver, created_at=strategy.created_at
                )
                if strategy
                else None,
            )
        )
    return out


@router.get("/populations", response_model=Page[PopulationOut], tags=["populations"])
def list_populations(
    engine: EngineDep, limit: Limit = 20, cursor: Cursor = None, run_id: RunFilter = None
) -> Page[PopulationOut]:
    statement = sa.select(Population)
    if run_id is not None:
        statement = statement.where(Population.run_id == run_id)
    with read_session(engine) as session:
        return fetch_page(session, statement, Population.id, limit, cursor, lambda rows: _population_out(session, rows))


@router.get("/populations/{population_id}", response_model=PopulationOut, tags=["populations"])
def show_population(engine: EngineDep, population_id: IdPath) -> PopulationOut:
    with read_session(engine) as session:
        return _population_out(session, [get_population(session, population_id)])[0]


@router.get("/populations/{population_id}/meta-strategies", response_model=Page[MetaStrategyOut], tags=["populations"])
def list_meta_strategies(
    engine: EngineDep,
    population_id: IdPath,
    limit: Limit = 50,
    cursor: Annotated[int | None, Query(ge=0, le=ID_MAX, description="`next_cursor` (an iteration)")] = None,
    iteration: Annotated[int | None, Query(ge=0, le=ID_MAX, description="only this iteration")] = None,
) -> Page[MetaStrategyOut]:
    """The population's meta-strategies by iteration, latest first."""
    with read_session(engine) as session:
        get_population(session, population_id)
        statement = sa.select(MetaStrategy).where(MetaStrategy.population_id == population_id)
        if iteration is not None:
            statement = statement.where(MetaStrategy.iteration == iteration)
        return fetch_page(
            session,
            statement,
            MetaStrategy.iteration,
            limit,
            cursor,
            each(MetaStrategyOut),
        )
