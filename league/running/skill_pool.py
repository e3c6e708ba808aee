"""A run's skill pool in the database, one function per step: register the shipped skills as the
first version, read the networks a version plays, grow it by refined skills into a new version,
and the high level's head sizes over a version (`sim.options.SkillPool` is the pool itself)."""

from __future__ import annotations

from typing import Any

from league.store import registry
from sim.options import DEFAULT_POOL, SkillPool, grown_pool
from sim.spec import ROLES
from workers import checkpoint


def head_sizes(pool: Any) -> tuple[int, ...]:
    """The high level's head sizes for a skill pool version: its options per role (the shipped
    pool's when the run has none)."""
    if pool is None:
        return DEFAULT_POOL.head_sizes
    counts = {role: 0 for role in ROLES}
    for entry in pool.entries:
        counts[entry.role] += 1
    return tuple(counts[role] for role in ROLES)


def register_skill_pool(s: Any, run_id: int) -> None:
    """The shipped skills (policies of kind `skill`, stage 1, by checkpoint and sha256) and the
    skill pool version whose options they fill, for a run of high-level policies."""
    ids: dict[str, int] = {}
    for skill in DEFAULT_POOL.skills():
        path = checkpoint.shipped_checkpoint(skill)
        ids[skill] = registry.register_policy(s, run_id, f"skill-{skill}", "skill", skill=skill, stage=1,
                                              checkpoint_path=str(path),
                                              checkpoint_sha256=checkpoint.file_sha256(path)).id
    registry.add_skill_pool_version(s, run_id, pool_options(DEFAULT_POOL, ids))


def pool_options(pool: SkillPool, ids: dict[str, int]) -> list[registry.PoolOption]:
    """The database rows of a skill pool: per role and option, its skill and the policy (by the
    option's network key in `ids`) that plays it."""
    return [registry.PoolOption(role, k, option.skill, ids[option.key])
            for role, head in zip(ROLES, pool.heads, strict=True) for k, option in enumerate(head)]


def refined_key(skill: str, sha256: str) -> str:
    """A refined network's key in the skill pool (and its options' names): skill@sha256 prefix."""
    return f"{skill}@{sha256[:8]}"


def pool_networks(s: Any, pool: Any) -> tuple[dict[str, int], list[dict[str, str]]]:
    """The policy id of each network key a pool version plays, and its refined networks (beyond
    the shipped skills) in the order they joined (by policy id), as `workers.hierarchy.pool_of`
    reads them: {"skill", "key", "path"}."""
    ids = sorted({e.policy_id for e in pool.entries if e.policy_id is not None})
    by_key, refined = {}, []
    for policy in sorted(registry.get_policies(s, ids), key=lambda p: p.id):
        key = refined_key(policy.skill, policy.checkpoint_sha256) if policy.stage == 3 else policy.skill
        by_key[key] = policy.id
        if policy.stage == 3:
            refined.append({"skill": policy.skill, "key": key, "path": policy.checkpoint_path})
    return by_key, refined


def refined_networks(s: Any, pool: Any) -> list[dict[str, str]]:
    return [] if pool is None else pool_networks(s, pool)[1]


def grow_skill_pool(s: Any, run_id: int, pool: Any, new: list[tuple[str, int, str]]) -> Any:
    """A new skill pool version: `pool`'s options and, per refined (skill, policy id, key) of
    `new`, one new option per option of that skill in its role's head (`SkillPool.grow`)."""
    by_key, refined = pool_networks(s, pool)
    grown = grown_pool([(r["skill"], r["key"]) for r in refined] + [(skill, key) for skill, _, key in new])
    by_key.update({key: policy_id for _, policy_id, key in new})
    return registry.add_skill_pool_version(s, run_id, pool_options(grown, by_key))
