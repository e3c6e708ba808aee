"""The population registry: runs, policies, populations and their members, meta-strategies,
and skill pool versions. Every function works inside the caller's session (one transaction
for several steps); ``league.store.db.write_session`` opens one."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from league.meta.solvers import get_solver
from league.store.errors import UnknownId
from league.store.models import (
    FINISHED_RUN_STATES,
    LEAGUE_ROLES,
    POLICY_KINDS,
    RUN_STATES,
    MetaStrategy,
    Policy,
    Population,
    PopulationMember,
    Run,
    SkillPoolEntry,
    SkillPoolVersion,
    utcnow,
)
from sim.errors import UserError

SHA256 = re.compile(r"[0-9a-f]{64}")
WEIGHT_SUM_ATOL = 1e-6


T = TypeVar("T")

def create_run(session: Session, name: str, config: dict[str, Any] | None = None) -> Run:
    if session.scalar(sa.select(Run.id).where(Run.name == name)) is not None:
        raise UserError(f"a run named {name!r} already exists")
    run = Run(name=name, config=config or {})
    session.add(run)
    session.flush()
    return run


def get_row(session: Session, model: type[T], row_id: int, what: str) -> T:
    """The row of `model` with this id; an unknown id is an `UnknownId` naming `what` and the id."""
    row = session.get(model, row_id)
    if row is None:
        raise UnknownId(what, [row_id])
    return row


def get_run(session: Session, run_id: int) -> Run:
    return get_row(session, Run, run_id, "run")


def set_run_status(session: Session, run_id: int, status: str) -> Run:
    """The run's status; a finished one (done or failed) says when, a created or running one has not finished."""
    if status not in RUN_STATES:
        raise UserError(f"unknown run status {status!r}; one of {', '.join(RUN_STATES)}")
    run = get_run(session, run_id)
    run.status = status
    run.finished_at = utcnow() if status in FINISHED_RUN_STATES else None
    return run


def latest_run(session: Session) -> Run | None:
    return session.scalars(sa.select(Run).order_by(Run.id.desc()).limit(1)).first()


def register_policy(
    session: Session,
    run_id: int,
    name: str,
    kind: str,
    *,
    skill: str | None = None,
    role: str | None = None,
    league_role: str | None = None,
    stage: int | None = None,
    parent_id: int | None = None,
    checkpoint_path: str | None = None,
    checkpoint_sha256: str | None = None,
    meta: dict[str, Any] | None = None,
) -> Policy:
    """Add a policy to a run. ``kind`` is one of ``POLICY_KINDS``; a checkpoint's sha256 is 64
    lowercase hex digits; ``parent_id`` (the policy it was trained from) must exist."""
    get_run(session, run_id)
    if kind not in POLICY_KINDS:
        raise UserError(f"unknown policy kind {kind!r}; choose one of {', '.join(POLICY_KINDS)}")
    if league_role is not None and league_role not in LEAGUE_ROLES:
        raise UserError(f"unknown league role {league_role!r}; choose one of {', '.join(LEAGUE_ROLES)}")
    if checkpoint_sha256 is not None and not SHA256.fullmatch(checkpoint_sha256):
        raise UserError(f"checkpoint sha256 {checkpoint_sha256!r} is not 64 lowercase hex digits")
    if parent_id is not None:
        get_policy(session, parent_id)
    policy = Policy(
        run_id=run_id,
        name=name,
        kind=kind,
        skill=skill,
        role=role,
        league_role=league_role,
        stage=stage,
        parent_id=parent_id,
        checkpoint_path=checkpoint_path,
        checkpoint_sha256=checkpoint_sha256,
        meta=meta or {},
    )
    session.add(policy)
    session.flush()
    return policy


def get_policy(session: Session, policy_id: int) -> Policy:
    return get_row(session, Policy, policy_id, "policy")


def get_policies(session: Session, policy_ids: Sequence[int]) -> list[Policy]:
    """The policies in the order asked; every unknown id is named in one error."""
    found = {p.id: p for p in session.scalars(sa.select(Policy).where(Policy.id.in_(policy_ids)))}
    if missing := set(policy_ids) - set(found):
        raise UnknownId("policy", missing)
    return [found[pid] for pid in policy_ids]


def lineage(session: Session, policy_id: int) -> list[Policy]:
    """The policy, its parent, its parent's parent, ... (oldest last)."""
    chain = [get_policy(session, policy_id)]
    while chain[-1].parent_id is not None:
        chain.append(get_policy(session, chain[-1].parent_id))
    return chain


def create_population(session: Session, run_id: int, name: str, solver: str) -> Population:
    """A population whose meta-strategy the named solver (``league.meta.solvers.SOLVERS``) gives."""
    get_run(session, run_id)
    get_solver(solver)
    population = Population(run_id=run_id, name=name, solver=solver)
    session.add(population)
    session.flush()
    return population


def find_population(session: Session, name: str, run: str | None = None) -> Population | None:
    """The population called `name` in the newest run (or in the run called `run`)."""
    query = sa.select(Population).join(Run).where(Population.name == name)
    if run is not None:
        query = query.where(Run.name == run)
    return session.scalars(query.order_by(Run.id.desc())).first()


def members_and_weights(session: Session, population: Population) -> tuple[list[Policy], list[float]]:
    """The members, in joining order, and their weights in the latest meta-strategy (uniform when
    it does not cover exactly these members)."""
    members = [m.policy for m in population.members]
    strategy = latest_meta_strategy(session, population.id)
    ids = [p.id for p in members]
    if strategy is not None and strategy.policy_ids == ids:
        return members, [float(w) for w in strategy.weights]
    return members, [1.0 / len(ids)] * len(ids) if ids else []


def own_env_steps(policies: Sequence[Policy]) -> int:
    """The environment steps of the policies' own training, summed (a built-in's is 0)."""
    return sum(int(p.meta.get("env_steps", 0)) for p in policies)


def get_population(session: Session, population_id: int) -> Population:
    return get_row(session, Population, population_id, "population")


def add_member(session: Session, population_id: int, policy_id: int) -> PopulationMember:
    """Append a policy to a population (positions 0, 1, 2, ... in order of addition)."""
    get_population(session, population_id)
    get_policy(session, policy_id)
    if policy_id in member_ids(session, population_id):
        raise UserError(f"policy {policy_id} is already a member of population {population_id}")
    position = session.scalar(
        sa.select(sa.func.count()).where(PopulationMember.population_id == population_id)
    )
    member = PopulationMember(population_id=population_id, position=position, policy_id=policy_id)
    session.add(member)
    session.flush()
    return member


def member_ids(session: Session, population_id: int) -> list[int]:
    """The population's policy ids in member order."""
    return list(
        session.scalars(
            sa.select(PopulationMember.policy_id)
            .where(PopulationMember.population_id == population_id)
            .order_by(PopulationMember.position)
        )
    )


def record_meta_strategy(
    session: Session, population_id: int, iteration: int, solver: str, weights: Sequence[float]
) -> MetaStrategy:
    """Store a distribution over the population's current members (in member order)."""
    get_solver(solver)
    members = member_ids(session, get_population(session, population_id).id)
    array = np.asarray(weights, dtype=float)
    if array.shape != (len(members),):
        raise UserError(
            f"meta-strategy has {array.size} weights but population {population_id} has "
            f"{len(members)} members"
        )
    if not np.all(np.isfinite(array)) or array.min() < 0 or abs(array.sum() - 1) > WEIGHT_SUM_ATOL:
        raise UserError(f"meta-strategy weights {array.tolist()} are not a distribution")
    strategy = MetaStrategy(
        population_id=population_id,
        iteration=iteration,
        solver=solver,
        policy_ids=members,
        weights=array.tolist(),
    )
    session.add(strategy)
    session.flush()
    return strategy


def latest_meta_strategy(session: Session, population_id: int) -> MetaStrategy | None:
    return session.scalars(
        sa.select(MetaStrategy)
        .where(MetaStrategy.population_id == population_id)
        .order_by(MetaStrategy.iteration.desc())
        .limit(1)
    ).first()


@dataclass(frozen=True)
class PoolOption:
    """One option of one role's high-level head, filled by a skill (policy)."""

    role: str
    option: int
    skill: str
    policy_id: int | None = None


def add_skill_pool_version(session: Session, run_id: int, options: Sequence[PoolOption]) -> SkillPoolVersion:
    """A new skill pool version (numbered 1, 2, ... per run) holding exactly ``options``."""
    get_run(session, run_id)
    keys = [(o.role, o.option) for o in options]
    if len(set(keys)) != len(keys):
        raise UserError(f"skill pool options repeat a (role, option): {keys}")
    known = [o.policy_id for o in options if o.policy_id is not None]
    get_policies(session, known)
    previous = session.scalar(
        sa.select(sa.func.max(SkillPoolVersion.version)).where(SkillPoolVersion.run_id == run_id)
    )
    version = SkillPoolVersion(run_id=run_id, version=(previous or 0) + 1)
    session.add(version)
    session.flush()
    session.add_all(
        SkillPoolEntry(
            version_id=version.id, role=o.role, option=o.option, skill=o.skill, policy_id=o.policy_id
        )
        for o in options
    )
    session.flush()
    return version


def latest_skill_pool(session: Session, run_id: int) -> SkillPoolVersion | None:
    return session.scalars(
        sa.select(SkillPoolVersion)
        .where(SkillPoolVersion.run_id == run_id)
        .order_by(SkillPoolVersion.version.desc())
        .limit(1)
    ).first()
