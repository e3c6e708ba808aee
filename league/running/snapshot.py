"""The planner's view of the database and its decision written back, both inside the one
transaction in which the Coordinator plans (`league.running.planner` stays pure: state in, jobs out)."""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa

from league.evaluation.matrix import load_counts
from league.running.config import LeagueConfig
from league.running.planner import Decision, Snapshot
from league.store import jobs, registry
from league.store.models import Job, MatchResult, NashEvaluation


def read_snapshot(s: Any, config: LeagueConfig, run_id: int, population_id: int) -> Snapshot:
    """The run's failed jobs, its population's members, matrix and meta-strategy, what it has
    played and Nash-averaged, its finished refinements and its Stage III members."""
    failed = s.execute(sa.select(Job.id, Job.kind, Job.error).where(
        Job.run_id == run_id, Job.state == "failed")).all()
    members = registry.member_ids(s, population_id)
    strategy = registry.latest_meta_strategy(s, population_id)
    return Snapshot(
        failed=[tuple(row) for row in failed], members=members, counts=load_counts(s, members),
        spent_episodes=s.scalar(sa.select(sa.func.coalesce(sa.func.sum(MatchResult.episodes), 0))
                                .where(MatchResult.run_id == run_id)),
        strategy_ids=None if strategy is None else list(strategy.policy_ids),
        nash_done=s.scalar(sa.select(NashEvaluation.id).where(NashEvaluation.run_id == run_id)) is not None,
        population_id=population_id,
        refined=[(list(job.payload["skills"]), dict(job.result or {})) for job in s.scalars(
            sa.select(Job).where(Job.run_id == run_id, Job.kind == "refine_skill",
                                 Job.state == "done").order_by(Job.id))],
        stage3_members=stage3_members(s, config))


def stage3_members(s: Any, config: LeagueConfig) -> list[int]:
    if not config.stage3.skills:
        return []
    population = registry.find_population(s, config.stage3.population, run=config.run.name)
    return [] if population is None else registry.member_ids(s, population.id)


def apply_decision(s: Any, config: LeagueConfig, run_id: int, snapshot: Snapshot, decision: Decision) -> None:
    """The decision's jobs queued, its meta-strategy recorded and the run's status set."""
    for job in decision.jobs:
        jobs.enqueue(s, job.kind, job.payload, run_id=run_id, priority=job.priority,
                     max_attempts=config.jobs.max_attempts)
    if decision.strategy is not None:
        registry.record_meta_strategy(s, snapshot.population_id, len(snapshot.members), config.population.solver,
                                      decision.strategy)
    if decision.status is not None:
        registry.set_run_status(s, run_id, decision.status)
