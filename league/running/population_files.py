"""Shipped populations: a folder with `population.json` and the members' checkpoints.

`hcsp league export POPULATION --out DIR` writes one from the database: each member's
checkpoint (copied as `<sha256>.pt`, or the built-in it is), its sha256, its weight in the
latest meta-strategy, its training steps and wall time, and the skill pool's skills by sha256.
`hcsp eval matchup` takes such a `population.json` as a side, drawing one member per episode by
its weight, and a run's `population.start_from` imports its members; every checkpoint is
checked against its sha256 first.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import sqlalchemy as sa

from league.store import registry
from league.store.models import Policy
from sim.errors import UserError
from workers.checkpoint import checkpoint_file, file_sha256
from workers.population_file import FILE, FORMAT, member_meta, read_population_file


def export_population(engine: sa.Engine, name: str, out: str | Path, run: str | None = None) -> dict[str, Any]:
    """Writes OUT/population.json and the members' checkpoints; returns the document."""
    from league.store.db import read_session

    out = Path(out)
    with read_session(engine) as s:
        population = registry.find_population(s, name, run)
        if population is None:
            raise UserError(f"no population {name!r}" + (f" in run {run!r}" if run else ""))
        members, weights = registry.members_and_weights(s, population)
        if not members:
            raise UserError(f"population {name!r} has no members")
        strategy = registry.latest_meta_strategy(s, population.id)
        out.mkdir(parents=True, exist_ok=True)
        listed = []
        for policy, weight in zip(members, weights, strict=True):
            entry: dict[str, Any] = {"name": policy.name, "kind": policy.kind, "stage": policy.stage,
                                     "weight": float(weight), "steps": policy.meta.get("env_steps", 0),
                                     "wall_time_s": policy.meta.get("wall_time_s", 0.0),
                                     "win_rate_when_joining": policy.meta.get("win_rate")}
            if policy.meta.get("builtin"):
                entry["builtin"] = policy.meta["builtin"]
            else:
                target = out / f"{policy.checkpoint_sha256}.pt"
                try:
                    source = checkpoint_file(policy.checkpoint_path)
                except UserError as exc:
                    raise UserError(f"member {policy.name!r} cannot be exported: {exc}") from None
                shutil.copyfile(source, target)
                if file_sha256(target) != policy.checkpoint_sha256:
                    raise UserError(f"{policy.checkpoint_path}: sha256 differs from the registered one")
                entry.update({"checkpoint": target.name, "sha256": policy.checkpoint_sha256})
            # a Stage III high level's grown pool, and the networks its own drones run instead
            refined = [{"skill": network["skill"], "key": network["key"], **copy_skill(network["path"], out)}
                       for network in policy.meta.get("refined", [])]
            if refined:
                entry["refined"] = refined
            own = {key: copy_skill(path, out) for key, path in policy.meta.get("skills", {}).items()}
            if own:
                entry["skills"] = own
            listed.append(entry)
        document = {"format": FORMAT, "run": population.run.name, "population": population.name,
                    "solver": population.solver, "members": listed,
                    "training": training_behind(s, population, members),
                    "meta_strategy_iteration": None if strategy is None else strategy.iteration,
                    "skill_pool": skill_pool_listing(s, population.run_id)}
    (out / FILE).write_text(json.dumps(document, indent=2) + "\n")
    return document


def skill_pool_listing(s: Any, run_id: int) -> list[dict[str, str]]:
    """Every shipped skill the run's pool plays (its options' and the serve override's), by sha256."""
    rows = {p.skill: p for p in s.scalars(sa.select(Policy).where(
        Policy.run_id == run_id, Policy.kind == "skill", Policy.stage != 3))}
    return sorted(({"skill": k, "sha256": p.checkpoint_sha256} for k, p in rows.items()), key=lambda e: e["skill"])


def kept_candidate(engine: sa.Engine, run: str) -> tuple[Path, dict[str, Any]]:
    """The checkpoint folder of the candidate the run's last kept refinement saved (its best), and
    the Stage II population it started from as `export_candidate` takes it (from the database)."""
    from league.running.refinement import kept_candidates
    from league.store.db import read_session
    from league.store.locations import found
    from league.store.models import Run

    with read_session(engine) as s:
        row = s.scalars(sa.select(Run).where(Run.name == run)).first()
        if row is None:
            raise UserError(f"no run named {run!r} in this database")
        run_id, stage2_name = row.id, (row.config.get("population") or {}).get("name")
        stage2 = registry.find_population(s, stage2_name, run) if stage2_name else None
        members = registry.members_and_weights(s, stage2)[0] if stage2 is not None else []
        started_from = {"run": run, "population": stage2_name, "env_steps": registry.own_env_steps(members),
                        "skill_pool": skill_pool_listing(s, run_id)}
    kept = kept_candidates(engine, run_id)
    if not kept:
        raise UserError(f"run {run!r} has no kept Stage III refinement, so no candidate to export")
    return Path(found(kept[-1]["path"])).parent, started_from


def training_behind(s: Any, population: Any, members: list[Policy]) -> dict[str, Any]:
    """The environment steps of all the training behind a population, by part: its members' own
    and, for a Stage III population, the Stage II population it refined and the refinements."""
    from league.store.models import Job

    parts = {population.name: registry.own_env_steps(members)}
    stage2_name = (population.run.config.get("population") or {}).get("name")
    if any(m.stage == 3 for m in members) and stage2_name and stage2_name != population.name:
        stage2 = registry.find_population(s, stage2_name, population.run.name)
        if stage2 is not None:
            parts[stage2.name] = registry.own_env_steps(registry.members_and_weights(s, stage2)[0])
        refinements = s.scalars(sa.select(Job).where(Job.run_id == population.run_id, Job.kind == "refine_skill",
                                                     Job.state == "done"))
        parts["refinements"] = sum(int((j.result or {}).get("env_steps", 0)) for j in refinements)
    return {"env_steps": sum(parts.values()), "parts": parts}


def copy_skill(path: str, out: Path) -> dict[str, str]:
    """A skill network copied as OUT/skills/<sha256>.pt: its entry's checkpoint and sha256."""
    source = checkpoint_file(path)
    sha = file_sha256(source)
    target = out / "skills" / f"{sha}.pt"
    target.parent.mkdir(exist_ok=True)
    shutil.copyfile(source, target)
    return {"checkpoint": f"skills/{target.name}", "sha256": sha}


def import_members(s: Any, population: Any, path: str, size: int) -> None:
    """The members of a shipped population.json, registered as they play (their kind and stage,
    their checkpoint and sha256 there, their grown pool and their own skills) and added to
    `population` in their order."""
    _, members = read_population_file(path)
    if len(members) > size:
        raise UserError(f"population.start_from {path} has {len(members)} members, more than population.size {size}")
    for m in members:
        meta = {k: m[k] for k in ("steps", "wall_time_s") if k in m}
        meta.update({"env_steps": m.get("steps", 0), "win_rate": m.get("win_rate_when_joining"), "imported_from": path})
        kind, stage = m.get("kind", "high_level"), m.get("stage", 2)
        if "builtin" in m:
            row = registry.register_policy(s, population.run_id, m["name"], kind, stage=stage,
                                           meta={**meta, "builtin": m["builtin"]})
        else:
            row = registry.register_policy(s, population.run_id, m["name"], kind, stage=stage,
                                           checkpoint_path=m["path"], checkpoint_sha256=m["sha256"],
                                           meta={**meta, **member_meta(m)})
        registry.add_member(s, population.id, row.id)
