"""Stage III refinement jobs: a `refine_skill` job started on one worker from the Stage II
population's leader and meta-strategy, its progress read from the worker's progress lines, and
its result registered (the best checkpoint's refined skills, and the grown skill pool version
when it passed the threshold). Each function takes the Coordinator `c` and changes its state."""

from __future__ import annotations

import json
from typing import Any

import ray
import sqlalchemy as sa

from league.running.skill_pool import grow_skill_pool, refined_key
from league.store import jobs, registry
from league.store.db import read_session, with_retry, write_session
from league.store.models import Job, Policy
from sim.errors import UserError
from sim.options import REFINABLE, REPLACEABLE
from workers import checkpoint
from workers.progress import logged_pace


def stage2_leader(c: Any, members: list[int], weights: list[float]) -> int:
    """The Stage II high level Stage III starts from: the learned member of largest Nash weight."""
    with read_session(c.engine) as s:
        learned = [(w, pid) for pid, w in zip(members, weights, strict=True)
                   if registry.get_policy(s, pid).checkpoint_path is not None]
    if not learned:
        raise UserError("Stage III needs a learned Stage II high level; the population holds only built-in ones")
    return max(learned)[1]


def start_refine(c: Any, job: Job) -> None:
    """One refinement (Algorithm 1's inner loop for the job's skills) on one worker, which
    resumes from its folder's last.pt when the job is redone."""
    skills = list(job.payload["skills"])
    with read_session(c.engine) as s:
        members = registry.member_ids(s, c.population_id)
        strategy = registry.latest_meta_strategy(s, c.population_id)
    if not members or strategy is None or strategy.policy_ids != members:
        jobs.fail(c.engine, job.id, c.name, "a refinement needs the Stage II population's meta-strategy")
        return
    try:
        leader = stage2_leader(c, members, list(strategy.weights))
    except UserError as exc:
        jobs.fail(c.engine, job.id, c.name, str(exc))
        return
    opponents = [ray.get(c.side(pid))[0] for pid in members]
    r, h = c.config.stage3, c.config.high_level
    high_level, weights, frozen = opponents[members.index(leader)]["path"], list(strategy.weights), {}
    kept = kept_candidates(c.engine, c.run_id)
    if r.build_on_kept and kept:  # from the last kept candidate, playing every skill kept so far
        high_level, frozen = kept[-1]["path"], dict(kept[-1]["skills"])
    if r.opponents == "league" and kept:  # Stage II and each kept candidate: K + 1 equal members
        share = 1.0 / (len(kept) + 1)
        opponents, weights = [*opponents, *kept], [w * share for w in weights] + [share] * len(kept)
    out = c.artifacts / "stage3" / f"refine-{'-'.join(skills)}-job{job.id}"
    k = c.idle.pop()
    kwargs = {"skills": skills, "high_level": high_level, "opponents": opponents, "frozen": frozen,
              "weights": weights, "updates": r.updates, "checkpoint_every": r.checkpoint_every,
              "out": str(out), "rollout_steps": r.rollout_steps, "seed": c.config.run.seed + 7 * job.id,
              "kl_coef": r.kl_coef, "ppo": {"actor_lr": r.actor_lr, "critic_lr": r.critic_lr},
              "high_level_ppo": {"lr": h.lr, "epochs": h.epochs, "minibatches": h.minibatches, "gamma": h.gamma},
              "win_reward": h.win_reward, "hit_reward": h.hit_reward, "eval_episodes": r.eval_episodes,
              "eval_seeds": r.eval_seeds, "threshold": r.threshold, "processes": r.processes, "overlap": r.overlap,
              "flat_after": r.flat_after, "stage1_episodes": r.stage1_episodes,
              "refine_high_level": r.refine_high_level}
    c.pending[c.workers[k].refine.remote(r.games, kwargs)] = ("refine", k, job.id)
    c.refining = {"job_id": job.id, "worker": k, "out": out, "skills": skills, "parent": leader,
                  "opponents": [{"kind": o["kind"], "path": o.get("path"), "skills": sorted(o.get("skills") or {}),
                                 "weight": w} for o, w in zip(opponents, weights, strict=True)]}


def kept_refinements(engine: sa.Engine, run_id: int) -> list[Job]:
    """The run's finished refinement jobs that passed their threshold and saved a candidate, in
    the order they finished (detached rows)."""
    with read_session(engine) as s:
        done = s.scalars(sa.select(Job).where(Job.run_id == run_id, Job.kind == "refine_skill", Job.state == "done")
                         .order_by(Job.finished_at, Job.id)).all()
        kept = [j for j in done if (j.result or {}).get("kept") and "candidate" in j.result]
        s.expunge_all()
        return kept


def kept_candidates(engine: sa.Engine, run_id: int) -> list[dict[str, Any]]:
    """The candidates (high-level sides: the copy and the skills its drones ran) of the run's
    finished refinements that passed their threshold, in the order they finished."""
    return [dict(j.result["candidate"]) for j in kept_refinements(engine, run_id)]


def replaced_skills(engine: sa.Engine, run_id: int) -> dict[str, str]:
    """The serve override's networks ({skill: checkpoint}) the run's kept refinements replaced, a
    later one over an earlier: a Stage III high level's drones run them instead of the shipped ones."""
    return {skill: path for candidate in kept_candidates(engine, run_id)
            for skill, path in candidate["skills"].items() if skill in REPLACEABLE}


def refine_done(c: Any, worker: int, job_id: int, result: dict[str, Any]) -> None:
    """Registers the best checkpoint's refined skills (kind skill, stage 3, their shipped skill
    as parent) and, when it passed the threshold, the grown skill pool version."""
    from workers.stage3 import candidate_spec

    against = (c.refining or {}).get("opponents", [])
    c.refining = None
    c.idle.add(worker)
    best = result["best"]
    keys: dict[str, str] = {}
    stored_paths: dict[str, str] = {}  # each refined skill's stored checkpoint

    def attempt() -> int | None:
        with write_session(c.engine) as s:
            ids = {}
            for skill, path in sorted(best["skills"].items()):
                stored, sha = checkpoint.store_file(path, c.artifacts / "skills")
                keys[skill], stored_paths[skill] = refined_key(skill, sha), str(stored)
                parent = s.scalars(sa.select(Policy).where(Policy.run_id == c.run_id,
                                                           Policy.name == f"skill-{skill}")).first()
                name = f"skill-{keys[skill]}"
                row = s.scalars(sa.select(Policy).where(Policy.run_id == c.run_id, Policy.name == name)).first()
                if row is None:
                    row = registry.register_policy(
                        s, c.run_id, name, "skill", skill=skill, stage=3,
                        parent_id=None if parent is None else parent.id, checkpoint_path=str(stored),
                        checkpoint_sha256=sha, meta={"job_id": job_id, "win_rate": best["win_rate"],
                                                     "update": best["update"], "kept": result["kept"]})
                ids[skill] = row.id
            if not result["kept"]:
                return None
            pool = registry.latest_skill_pool(s, c.run_id)
            if any(e.policy_id in ids.values() for e in pool.entries):  # a redone job: grown already
                return pool.version
            new = [(skill, ids[skill], keys[skill]) for skill in ids if skill in REFINABLE]
            # a kept Serve or Receive replaces the team's network (`replaced_skills`), the pool stays
            return grow_skill_pool(s, c.run_id, pool, new).version if new else pool.version

    version = with_retry(attempt)
    candidate = candidate_spec({**best, "skills": stored_paths})  # the side it plays, from the stored skills
    jobs.finish(c.engine, job_id, c.name, {
        "candidate": candidate, "opponents": against,
        "skills": sorted(best["skills"]), "kept": result["kept"], "best_win_rate": best["win_rate"],
        "best_update": best["update"], "keys": keys, "skill_pool_version": version,
        "threshold": result["threshold"], "env_steps": result["env_steps"],
        "updates": result.get("updates"), "stopped_early": result.get("stopped_early", False),
        "curve": result.get("curve", []), "stage1": result.get("stage1", {}),
        "checkpoints": [{"update": r["update"], "win_rate": r["win_rate"]} for r in result["checkpoints"]]})
    c.env_steps += result["env_steps"]
    c.completed += 1


def refine_pace(c: Any) -> dict[str, Any]:
    """What the refinement's heartbeat carries: its updates of `[stage3] updates` done, its steps,
    their rate and the seconds left (at the steps per update so far)."""
    updates, of = refine_progress(c)["updates"], c.config.stage3.updates
    logged = logged_pace(c.refining["out"]) or {}
    steps, rate = logged.get("steps"), logged.get("steps_per_s")
    eta = (of - updates) * steps / updates / rate if updates and steps and rate else None
    return {"progress": min(updates / of, 0.99), "steps": steps, "steps_per_s": rate, "eta_s": eta}


def refine_progress(c: Any) -> dict[str, Any]:
    """The refinement in flight, from the progress lines its worker writes."""
    r, last = c.refining, {}
    history = r["out"] / "progress.jsonl"
    if history.exists():
        lines = history.read_text().splitlines()
        last = json.loads(lines[-1]) if lines else {}
    return {"job_id": r["job_id"], "kind": "refine_skill", "skills": r["skills"], "generation": 0,
            "updates": last.get("update", 0), "of": c.config.stage3.updates,
            "env_steps": last.get("steps", 0), "win_rate": last.get("win_rate")}
