"""The league database's tables, as SQLAlchemy 2 declarative models.

Everything the Coordinator must remember to rebuild itself after a restart lives here; the
win-rate matrix is not stored (it is derived from ``match_results`` by ``league.evaluation.matrix``).
The API reads these tables; change them only additively, with a new Alembic migration.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from league.store.locations import PortableJSON, PortablePath

POLICY_KINDS = ("skill", "high_level", "flat")
JOB_STATES = ("queued", "running", "done", "failed")
# A policy's role in a league (AlphaStar's): a main agent, a main exploiter (plays the current main
# agents), a league exploiter (plays the whole league), or an exploiter of one fixed target.
LEAGUE_ROLES = ("main", "main_exploiter", "league_exploiter", "exploiter")
RUN_STATES = ("created", "running", "done", "failed")
FINISHED_RUN_STATES = ("done", "failed")


def utcnow() -> datetime:
    return datetime.now(UTC)


def _one_of(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON, datetime: DateTime(timezone=True)}


class Run(Base):
    """One league run: a config and everything it produced."""

    __tablename__ = "runs"
    __table_args__ = (CheckConstraint(_one_of("status", RUN_STATES), name="ck_runs_status"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    config: Mapped[dict[str, Any]] = mapped_column(PortableJSON, default=dict)
    status: Mapped[str] = mapped_column(String(16), default="created")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None]

    policies: Mapped[list[Policy]] = relationship(back_populates="run", order_by="Policy.id")
    populations: Mapped[list[Population]] = relationship(back_populates="run", order_by="Population.id")


class Policy(Base):
    """A trained (or rule-based) policy: a skill, a high-level strategy, or a flat policy."""

    __tablename__ = "policies"
    __table_args__ = (
        CheckConstraint(_one_of("kind", POLICY_KINDS), name="ck_policies_kind"),
        CheckConstraint(
            "checkpoint_sha256 IS NULL OR length(checkpoint_sha256) = 64", name="ck_policies_sha"
        ),
        UniqueConstraint("run_id", "name", name="uq_policies_run_name"),
        Index("ix_policies_run_kind", "run_id", "kind"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(200))
    kind: Mapped[str] = mapped_column(String(16))
    # A skill policy names its skill (serve, receive, set_hover, ...); a policy that plays one
    # role (FirstPass, SecPass, Att) names it; a team-level policy leaves both empty.
    skill: Mapped[str | None] = mapped_column(String(64))
    role: Mapped[str | None] = mapped_column(String(32))
    league_role: Mapped[str | None] = mapped_column(String(32))  # one of LEAGUE_ROLES, or none
    stage: Mapped[int | None]
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("policies.id"))
    checkpoint_path: Mapped[str | None] = mapped_column(PortablePath)  # relative to the repository (locations)
    checkpoint_sha256: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    meta: Mapped[dict[str, Any]] = mapped_column(PortableJSON, default=dict)

    run: Mapped[Run] = relationship(back_populates="policies")
    parent: Mapped[Policy | None] = relationship(remote_side=[id])


class Population(Base):
    """An ordered set of policies that a meta-solver mixes (one per method: Stage II, SP, ...)."""

    __tablename__ = "populations"
    __table_args__ = (UniqueConstraint("run_id", "name", name="uq_populations_run_name"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(200))
    solver: Mapped[str] = mapped_column(String(32))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    run: Mapped[Run] = relationship(back_populates="populations")
    members: Mapped[list[PopulationMember]] = relationship(
        back_populates="population", order_by="PopulationMember.position"
    )
    meta_strategies: Mapped[list[MetaStrategy]] = relationship(
        back_populates="population", order_by="MetaStrategy.iteration"
    )


class PopulationMember(Base):
    __tablename__ = "population_members"
    __table_args__ = (UniqueConstraint("population_id", "policy_id", name="uq_population_members_policy"),)

    population_id: Mapped[int] = mapped_column(
        ForeignKey("populations.id", ondelete="CASCADE"), primary_key=True
    )
    position: Mapped[int] = mapped_column(primary_key=True)
    policy_id: Mapped[int] = mapped_column(ForeignKey("policies.id"))
    added_at: Mapped[datetime] = mapped_column(default=utcnow)

    population: Mapped[Population] = relationship(back_populates="members")
    policy: Mapped[Policy] = relationship()


class SkillPoolVersion(Base):
    """One version of the skill pool: which skill policy fills each option of each role's head."""

    __tablename__ = "skill_pool_versions"
    __table_args__ = (UniqueConstraint("run_id", "version", name="uq_skill_pool_versions_run_version"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    version: Mapped[int]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    entries: Mapped[list[SkillPoolEntry]] = relationship(
        back_populates="pool_version", order_by="(SkillPoolEntry.role, SkillPoolEntry.option)"
    )


class SkillPoolEntry(Base):
    __tablename__ = "skill_pool_entries"

    version_id: Mapped[int] = mapped_column(
        ForeignKey("skill_pool_versions.id", ondelete="CASCADE"), primary_key=True
    )
    role: Mapped[str] = mapped_column(String(32), primary_key=True)
    option: Mapped[int] = mapped_column(primary_key=True)
    skill: Mapped[str] = mapped_column(String(64))
    policy_id: Mapped[int | None] = mapped_column(ForeignKey("policies.id"))

    pool_version: Mapped[SkillPoolVersion] = relationship(back_populates="entries")


class Job(Base):
    """Work for an actor (train a skill, train a best response, play a matchup, ...)."""

    __tablename__ = "jobs"
    __table_args__ = (
        CheckConstraint(_one_of("state", JOB_STATES), name="ck_jobs_state"),
        Index("ix_jobs_state_priority", "state", "priority", "id"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(64))
    payload: Mapped[dict[str, Any]] = mapped_column(PortableJSON, default=dict)
    state: Mapped[str] = mapped_column(String(16), default="queued")
    priority: Mapped[int] = mapped_column(default=0)
    attempts: Mapped[int] = mapped_column(default=0)
    max_attempts: Mapped[int] = mapped_column(default=3)
    worker: Mapped[str | None] = mapped_column(String(200))
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    steps: Mapped[int | None] = mapped_column(BigInteger)  # environment steps so far, where the kind tells
    steps_per_s: Mapped[float | None] = mapped_column(Float)  # its recent rate
    eta_s: Mapped[float | None] = mapped_column(Float)  # the seconds it expects still to need
    result: Mapped[dict[str, Any] | None] = mapped_column(PortableJSON)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    claimed_at: Mapped[datetime | None]
    heartbeat_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]


class MatchResult(Base):
    """Counts of one batch of episodes between two sides, from side A's point of view.

    A side is either one policy or a population played as a mixture (``*_weights`` aligned with
    the population's member positions). ``idempotency_key`` (job id and seed) makes a retried
    job's result count once.
    """

    __tablename__ = "match_results"
    __table_args__ = (
        CheckConstraint("wins >= 0 AND draws >= 0 AND losses >= 0", name="ck_match_results_nonneg"),
        CheckConstraint("wins + draws + losses = episodes", name="ck_match_results_total"),
        CheckConstraint(
            "(side_a_policy_id IS NULL) <> (side_a_population_id IS NULL)", name="ck_match_results_side_a"
        ),
        CheckConstraint(
            "(side_b_policy_id IS NULL) <> (side_b_population_id IS NULL)", name="ck_match_results_side_b"
        ),
        Index("ix_match_results_policies", "side_a_policy_id", "side_b_policy_id"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id"))
    idempotency_key: Mapped[str] = mapped_column(String(200), unique=True)
    side_a_policy_id: Mapped[int | None] = mapped_column(ForeignKey("policies.id"))
    side_a_population_id: Mapped[int | None] = mapped_column(ForeignKey("populations.id"))
    side_a_weights: Mapped[list[Any] | None] = mapped_column(JSON)
    side_b_policy_id: Mapped[int | None] = mapped_column(ForeignKey("policies.id"))
    side_b_population_id: Mapped[int | None] = mapped_column(ForeignKey("populations.id"))
    side_b_weights: Mapped[list[Any] | None] = mapped_column(JSON)
    seed: Mapped[int]
    episodes: Mapped[int]
    wins: Mapped[int]
    draws: Mapped[int]
    losses: Mapped[int]
    # fault reason (as the referee names it, prefixed "a:" or "b:" for the side that faulted) -> count
    fault_counts: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class MetaStrategy(Base):
    """A meta-solver's distribution over a population's members at one PSRO iteration."""

    __tablename__ = "meta_strategies"
    __table_args__ = (UniqueConstraint("population_id", "iteration", name="uq_meta_strategies_iteration"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    population_id: Mapped[int] = mapped_column(ForeignKey("populations.id", ondelete="CASCADE"))
    iteration: Mapped[int]
    solver: Mapped[str] = mapped_column(String(32))
    policy_ids: Mapped[list[Any]] = mapped_column(JSON)
    weights: Mapped[list[Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    population: Mapped[Population] = relationship(back_populates="meta_strategies")


class NashEvaluation(Base):
    """Nash averaging (docs/numbers.md): a policy set, its payoffs, the max-entropy Nash mixture,
    and each population's win rate against that mixture (``results``: population id -> dict)."""

    __tablename__ = "nash_evaluations"

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id"))
    solver: Mapped[str] = mapped_column(String(32), default="maxent_nash")
    policy_ids: Mapped[list[Any]] = mapped_column(JSON)
    payoff: Mapped[list[Any]] = mapped_column(JSON)
    weights: Mapped[list[Any]] = mapped_column(JSON)
    results: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Replay(Base):
    """An MCAP replay file of one episode or match, in the run's artifact directory.

    ``path`` is relative to the artifact directory (never a client-supplied path); the API serves
    a replay by id only.
    """

    __tablename__ = "replays"
    __table_args__ = (Index("ix_replays_run", "run_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id"))
    path: Mapped[str] = mapped_column(String(500), unique=True)
    sha256: Mapped[str] = mapped_column(String(64))
    size_bytes: Mapped[int]
    episodes: Mapped[int]
    duration_s: Mapped[float] = mapped_column(Float)
    # run, job, policies, seed, outcome, reason: what the file's own metadata record says
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Report(Base):
    """A results report written by `hcsp report` (league/studies/report.py): the runs it read, where its
    Markdown went, its headline table (rows of what, ours, the paper's) and its full text."""

    __tablename__ = "reports"

    id: Mapped[int] = mapped_column(primary_key=True)
    runs: Mapped[list[Any]] = mapped_column(JSON)
    path: Mapped[str] = mapped_column(PortablePath)
    headline: Mapped[list[Any]] = mapped_column(JSON)
    markdown: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class ExploitabilityEvaluation(Base):
    """Exploiters trained against one fixed target (`league.studies.exploitability`): the target's label,
    the evaluation's configuration (kinds, seeds, budgets) and its results (per kind, each seed's
    head-to-head against the target and the mean and spread over seeds; the target's mirror match)."""

    __tablename__ = "exploitability_evaluations"
    __table_args__ = (UniqueConstraint("run_id", name="uq_exploitability_run"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    target: Mapped[str] = mapped_column(String(500))
    config: Mapped[dict[str, Any]] = mapped_column(PortableJSON, default=dict)
    results: Mapped[dict[str, Any]] = mapped_column(PortableJSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None]
