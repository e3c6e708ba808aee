"""Training jobs: a flat policy trained by PPO (`train_flat`), a high level trained by MAPPO as a
best response (`train_high_level`: Stage II into the population, Stage III over the grown skill
pool), and the random high level that seeds a population (`seed_random`). A training takes every
worker: each iteration collects on all of them, then the one learner updates; its learning curve
goes to TensorBoard and the job's result, and the trained policy joins its population once.
Each function takes the Coordinator `c` and changes its state.

A training in flight saves its learner (networks, optimiser, counts, curve) every
`[jobs] resume_every_s` to ARTIFACTS/resume/jobJ.pt; when the job is redone (a killed run resumed, on
this machine or another) it goes on from there instead of from its first update.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import ray
import sqlalchemy as sa

from league.evaluation.matrix import load_counts
from league.meta.matchmaking import opponent_weights
from league.running.refinement import replaced_skills, stage2_leader
from league.running.skill_pool import head_sizes, refined_networks
from league.store import jobs, registry
from league.store.db import read_session, with_retry, write_session
from league.store.models import Job, Policy
from sim.errors import UserError, first_line
from workers import checkpoint, flat
from workers.highlevel import HighLevelPolicy
from workers.highlevel import save_content_addressed as save_high_level
from workers.learner import HighLevelLearner, remote_learner
from workers.ppo import Rollout
from workers.progress import ProgressLog, pace
from workers.stage2 import pool_identity

RESUME_FILE = "a training job's resume file"


@dataclass
class Training:
    """A training job in flight (`train_flat`, or a high-level best response): the learner and
    the iteration's collect tasks."""

    job_id: int
    generation: int
    learner: Any
    opponents: Any  # ObjectRef of the opponents' PolicyStates, or the high-level specs
    weights: list[float]
    kind: str = "train_flat"
    stage: int = 2  # a high level's stage: 2 (a best response in the population) or 3 (over the grown pool)
    parent: int | None = None  # the policy it starts from or descends from
    started: float = field(default_factory=time.monotonic)
    last: dict[str, Any] = field(default_factory=dict)  # the last update's statistics
    writer: Any = None  # its TensorBoard writer (high-level best responses)
    iteration: int = 0
    collecting: set[Any] = field(default_factory=set)
    collected: list[Any] = field(default_factory=list)
    curve: list[list[Any]] = field(default_factory=list)  # [environment steps, win rate] per update
    saved: float = field(default_factory=time.monotonic)  # when its resume file was last written
    state: Any = None  # ObjectRef of the learner's weights the next collection acts with
    collections: int = 0  # collections started
    stale: bool = False  # the collection under way acts one update behind the learner
    updating: bool = False  # an update in flight
    ready: tuple[list[Any], bool] | None = None  # a collection that finished during the update in flight
    stale_updates: int = 0  # updates from collections that acted one update behind
    paces: deque = field(default_factory=lambda: deque(maxlen=10))  # (seconds, env steps) of the last updates
    resumed_at: list[int] = field(default_factory=list)  # the updates it went on from, when redone
    wall_before_s: float = 0.0  # the wall time its resume file carried from the processes before

    def wall_time_s(self) -> float:
        """Its training's wall time so far, the processes before a restart included (`resume`)."""
        return round(time.monotonic() - self.started, 1)


def training_weights(c: Any, s: Any, members: list[int], strategy: Any) -> list[float]:
    """The mixture a new member trains against over ``members`` (`[matchmaking] opponents`): the
    meta-strategy, or PFSP by the newest member's win rates against each (draws as half)."""
    weighting = c.config.matchmaking.opponents
    if weighting == "meta_strategy":
        return list(strategy.weights)
    rates = load_counts(s, members).win_rates()[-1]
    return opponent_weights(weighting, strategy.weights, [None if np.isnan(r) else float(r) for r in rates])


def start_flat(c: Any, job: Job) -> None:
    generation = int(job.payload["generation"])
    with read_session(c.engine) as s:
        members = registry.member_ids(s, c.population_id)
        strategy = registry.latest_meta_strategy(s, c.population_id)
        weights = training_weights(c, s, members, strategy) if strategy and strategy.policy_ids == members else []
    sides = [ray.get(c.side(pid))[0] for pid in members]
    opponents = ray.put(sides if weights else [])
    if c.learner is None:  # one learner process for every training job: starting one costs seconds
        c.learner = remote_learner().remote()
    start = sides[-1] if c.config.train.warm_start and sides else None
    c.learner.reset.remote(c.config.train.ppo.model_dump(), seed=c.config.run.seed + generation,
                           start=start)
    c.training = Training(job.id, generation, c.learner, opponents, weights)
    resume(c, c.training)
    collect(c, reset=True)


def collect(c: Any, reset: bool) -> None:
    """The next collection on every worker, with the learner's weights as of its last finished
    update (one update behind when an update is under way: `[workers] overlap_updates`)."""
    t = c.training
    if t.state is None:
        t.state = t.learner.state.remote()
    state, t.stale = t.state, t.updating
    t.collections += 1
    c.idle.clear()
    h = c.config.high_level
    for k, worker in enumerate(c.workers):
        seed = c.config.run.seed + 1000 * t.generation + k
        if t.kind == "train_high_level":
            ref = worker.collect_high_level.remote(state, t.opponents, t.weights, h.rollout_steps,
                                                   seed + 100 * t.iteration, reset, h.reallocation,
                                                   h.win_reward, h.hit_reward, h.gamma, off_choices=h.off_choices)
        else:
            ref = worker.collect.remote(state, t.opponents, t.weights, c.config.train.rollout_steps, seed,
                                        reset)
        c.pending[ref] = ("collect", k, t.job_id)
        t.collecting.add(ref)
    t.collected = []


def training_step(c: Any, what: str, ref: Any, value: dict[str, Any], job_id: int | None = None) -> None:
    t = c.training
    if t is None or (job_id is not None and job_id != t.job_id):
        return  # a collection begun beside the last update of a training that has finished since
    if what == "collect":
        t.collecting.discard(ref)
        t.collected.append(ref)
        c.env_steps += value.env_steps if isinstance(value, Rollout) else value["env_steps"]
        if not t.collecting:
            if t.updating:  # it waits for the update in flight, then is the next one's
                t.ready = (t.collected, t.stale)
            else:
                update(c, t, t.collected, t.stale)
        return
    t.updating = False
    t.state = t.learner.state.remote()
    t.iteration += 1
    t.last = value
    t.paces.append((time.monotonic(), float(value.get("env_steps", 0))))
    curve(c, t, value)
    if time.monotonic() - t.saved >= c.config.jobs.resume_every_s:
        save_resume(c, t)
    if t.kind == "train_high_level":
        h = c.config.high_level
        steps, rate = value["env_steps"], value["win_rate"]
        if steps >= h.max_steps or (steps >= h.min_steps and rate is not None and rate >= h.threshold):
            finish_high_level(c, t, value)
            return
    elif t.iteration >= c.config.train.iterations:
        finish_flat(c, t, value)
        return
    if t.ready is not None:
        collected, stale = t.ready
        t.ready = None
        update(c, t, collected, stale)
    elif not t.collecting:
        collect(c, reset=False)


def update(c: Any, t: Training, collected: list[Any], stale: bool) -> None:
    """The learner's update from a finished collection; with `[workers] overlap_updates` the
    workers collect the next batch meanwhile (a flat training stops at its iterations)."""
    c.pending[t.learner.update.remote(*collected, stale=stale)] = ("update", None, t.job_id)
    t.updating, t.stale_updates = True, t.stale_updates + stale
    more = t.kind == "train_high_level" or t.collections < c.config.train.iterations
    if c.config.workers.overlap_updates and more:
        collect(c, reset=False)


def resume_file(c: Any, job_id: int) -> Path:
    return c.artifacts / "resume" / f"job{job_id}.pt"


def save_resume(c: Any, t: Training) -> None:
    """The training as it stands, for a redone job to go on from (written through a rename)."""
    snapshot = ray.get(t.learner.snapshot.remote())
    checkpoint.atomic_torch_save({**snapshot, "kind": t.kind, "generation": t.generation, "iteration": t.iteration,
                                  "curve_json": json.dumps(t.curve), "resumed_at_json": json.dumps(t.resumed_at),
                                  "wall_time_s": t.wall_time_s()},
                                 resume_file(c, t.job_id))
    t.saved = time.monotonic()


def resume(c: Any, t: Training) -> None:
    """A redone job's training goes on from its resume file, when one was written for it. A file
    that cannot be read, or is another training's, is set aside (`.unreadable`) and the training
    starts afresh, as it would without one."""
    path = resume_file(c, t.job_id)
    if not path.is_file():
        return
    try:
        payload = checkpoint.load_file(path, RESUME_FILE)
        if payload.get("kind") != t.kind or payload.get("generation") != t.generation:
            raise UserError(f"{path} is the resume file of another training")
        ray.get(t.learner.restore.remote(payload))
    except (UserError, AttributeError, KeyError, TypeError, ValueError, RuntimeError) as exc:  # its restore too
        print(f"{path}: {first_line(exc)}; the training starts afresh", flush=True)
        path.replace(path.with_suffix(".unreadable"))
        return
    t.iteration, t.curve = int(payload["iteration"]), json.loads(payload["curve_json"])
    t.collections = t.iteration
    t.resumed_at = [*json.loads(payload.get("resumed_at_json", "[]")), t.iteration]
    t.last = {"env_steps": int(payload.get("env_steps", 0))}
    t.wall_before_s = float(payload.get("wall_time_s", 0.0))
    t.started = time.monotonic() - t.wall_before_s  # its wall time counts the time before
    print(f"job {t.job_id}: the training goes on from update {t.iteration} ({path})", flush=True)


def finish_flat(c: Any, t: Training, stats: dict[str, Any]) -> None:
    state = ray.get(t.learner.state.remote())
    path, sha = flat.save(state, c.artifacts, {"run": c.config.run.name, "generation": t.generation,
                                               "env_steps": stats["env_steps"]})
    name = f"{c.config.population.name}-{t.generation}-job{t.job_id}"
    policy_id = register_member(c, name, kind="flat", stage=0, checkpoint_path=str(path), checkpoint_sha256=sha,
                                meta={"generation": t.generation, "env_steps": stats["env_steps"],
                                      "job_id": t.job_id, "updates": stats["updates"],
                                      "wall_time_s": t.wall_time_s()})
    training_done(c, t, {"policy_id": policy_id, "checkpoint": str(path), "env_steps": stats["env_steps"]})


def training_done(c: Any, t: Training, result: dict[str, Any]) -> None:
    """The training job is finished: its writer closed, the workers free again."""
    if t.writer is not None:
        t.writer.close()
    jobs.finish(c.engine, t.job_id, c.name, {**result, "curve": t.curve, "stale_updates": t.stale_updates,
                                             "wall_time_s": t.wall_time_s(),
                                             **({"resumed_at": t.resumed_at, "wall_time_before_s": t.wall_before_s}
                                                if t.resumed_at else {})})
    resume_file(c, t.job_id).unlink(missing_ok=True)
    for ref in [r for r, (what, _, job) in c.pending.items() if what == "collect" and job == t.job_id]:
        del c.pending[ref]  # a collection begun beside the last update: the workers finish it unread
    c.training = None
    c.idle = set(range(len(c.workers)))
    c.completed += 1


def start_high_level(c: Any, job: Job) -> None:
    """A best response against the population's members (opponents drawn per point by the mixture
    `training_weights` gives: the current meta-strategy by default)."""
    generation = int(job.payload["generation"])
    stage = int(job.payload.get("stage", 2))
    with read_session(c.engine) as s:
        members = registry.member_ids(s, c.population_id)
        strategy = registry.latest_meta_strategy(s, c.population_id)
        pool = registry.latest_skill_pool(s, c.run_id)
        heads, refined = head_sizes(pool), refined_networks(s, pool)
        ready = bool(members) and strategy is not None and strategy.policy_ids == members
        weights = training_weights(c, s, members, strategy) if ready else []
    if not ready:
        jobs.fail(c.engine, job.id, c.name, "a best response needs the population's meta-strategy")
        return
    opponents = [ray.get(c.side(pid))[0] for pid in members]
    parent, init, skills = None, None, {}
    if stage == 3:  # over the grown pool, against the Stage II population
        parent = stage2_leader(c, members, strategy.weights)
        skills = replaced_skills(c.engine, c.run_id)
        if c.config.stage3.high_level_init == "copy_average":
            init = opponents[members.index(parent)]["path"]
    if c.learner is None:
        c.learner = remote_learner(cls=HighLevelLearner).remote()
    h = c.config.high_level
    c.learner.reset.remote(list(heads), {"lr": h.lr, "epochs": h.epochs, "minibatches": h.minibatches,
                                         "gamma": h.gamma}, seed=c.config.run.seed + generation + 100 * stage,
                           refined=refined, init=init, skills=skills)
    c.training = Training(job.id, generation, c.learner, opponents, weights,
                          kind="train_high_level", stage=stage, parent=parent)
    resume(c, c.training)
    collect(c, reset=True)


def curve(c: Any, t: Training, stats: dict[str, Any]) -> None:
    """The trained policy's learning curve: TensorBoard scalars in ARTIFACTS/tb/generationN
    (win rate against the mixture it trains against, per update, and the losses), through the
    one progress logger (`workers.progress.ProgressLog`; the progress line is the Coordinator's),
    and (environment steps, win rate) per update in the job's result, kept in the database."""
    if t.writer is None:
        w = c.config.workers
        total = (c.config.high_level.max_steps if t.kind == "train_high_level"
                 else c.config.train.iterations * c.config.train.rollout_steps * w.rollout_workers * w.games_per_worker)
        t.writer = ProgressLog(None, "best_response", total, log=None, bar=False,
                               tb=c.artifacts / "tb" / f"generation{t.generation}-job{t.job_id}", every=1)
    keys = ("win_rate", "mean_return", "policy_loss", "value_loss", "entropy", "approx_kl", "transitions")
    t.writer.record({k: stats[k] for k in keys if stats.get(k) is not None}, stats["env_steps"])
    t.curve.append([int(stats["env_steps"]), None if stats.get("win_rate") is None else
                    round(float(stats["win_rate"]), 4)])


def finish_high_level(c: Any, t: Training, stats: dict[str, Any]) -> None:
    state = ray.get(t.learner.state.remote())
    policy = HighLevelPolicy(tuple(state["head_sizes"]))
    policy.load_state_dict(state["weights"])
    with read_session(c.engine) as s:
        pool = registry.latest_skill_pool(s, c.run_id)
        pool_version = None if pool is None else pool.version
        parent = (registry.member_ids(s, c.population_id) or [None])[-1]
    meta = {"run": c.config.run.name, "generation": t.generation, "env_steps": stats["env_steps"],
            "transitions": stats["transitions"], "updates": stats["updates"], "win_rate": stats["win_rate"],
            "wall_time_s": t.wall_time_s(), "skill_pool_version": pool_version,
            "reallocation": c.config.high_level.reallocation, "off_choices": c.config.high_level.off_choices}
    population_id, population_name = c.population_id, c.config.population.name
    if t.stage == 3:
        population_id, population_name = stage3_population_id(c), c.config.stage3.population
        parent = t.parent
        meta["refined"] = state["refined"]
        meta["high_level_init"] = c.config.stage3.high_level_init
        if state.get("skills"):  # the serve override's refined networks its drones run
            meta["skills"] = state["skills"]
    path, sha = save_high_level(policy, c.artifacts, pool_identity(state["refined"]), meta)
    name = f"{population_name}-{t.generation}-job{t.job_id}"
    policy_id = register_member(c, name, kind="high_level", stage=t.stage, parent_id=parent,
                                checkpoint_path=str(path), checkpoint_sha256=sha,
                                meta={**meta, "job_id": t.job_id}, population_id=population_id)
    training_done(c, t, {"policy_id": policy_id, "checkpoint": str(path), "env_steps": stats["env_steps"],
                         "win_rate": stats["win_rate"]})


def seed_random(c: Any, job: Job) -> None:
    """The population's first member: a uniformly random legal high level (no training)."""
    with read_session(c.engine) as s:
        pool = registry.latest_skill_pool(s, c.run_id)
    name = f"{c.config.population.name}-0-random"
    policy_id = register_member(c, name, kind="high_level", stage=2, meta={
        "builtin": "random", "generation": 0, "skill_pool_version": None if pool is None else pool.version})
    jobs.finish(c.engine, job.id, c.name, {"policy_id": policy_id})
    c.completed += 1


def adopt_candidate(c: Any, job: Job) -> None:
    """The Stage III population's member by `adopt_when_ungrown` or `adopt_when_grown`: the last
    kept candidate as it is (its high level copy, stage 3, its drones running the skills kept),
    with no training of its own; its parent is the Stage II leader the refinements started from."""
    from league.running.refinement import kept_refinements
    from workers import highlevel

    kept = kept_refinements(c.engine, c.run_id)
    with read_session(c.engine) as s:
        members = registry.member_ids(s, c.population_id)
        strategy = registry.latest_meta_strategy(s, c.population_id)
        pool = registry.latest_skill_pool(s, c.run_id)
    if not kept or strategy is None:
        jobs.fail(c.engine, job.id, c.name, "no refinement kept a candidate to adopt")
        return
    source = kept[-1]
    candidate = source.result["candidate"]
    path = checkpoint.checkpoint_file(candidate["path"])
    _, manifest = highlevel.load(path)
    meta = {"run": c.config.run.name, "generation": 0, "env_steps": 0, "adopted_from_job": source.id,
            "update": source.result.get("best_update"), "win_rate": source.result.get("best_win_rate"),
            "skills": dict(candidate["skills"]), "skill_pool_version": None if pool is None else pool.version,
            "refinement_steps": int(manifest.get("meta", {}).get("steps", 0))}
    policy_id = register_member(c, f"{c.config.stage3.population}-0-job{job.id}",
                                population_id=stage3_population_id(c), kind="high_level", stage=3,
                                parent_id=stage2_leader(c, members, list(strategy.weights)),
                                checkpoint_path=str(path), checkpoint_sha256=checkpoint.file_sha256(path), meta=meta)
    jobs.finish(c.engine, job.id, c.name, {"policy_id": policy_id, "adopted_from_job": source.id,
                                           "checkpoint": str(path)})
    c.completed += 1


def register_member(c: Any, name: str, population_id: int | None = None, **policy: Any) -> int:
    """Registers a policy (once: a redone job finds the policy its first attempt registered) and
    makes it a member of the population (the run's main one by default), in the league role of
    a main agent."""
    population_id = population_id or c.population_id
    policy.setdefault("league_role", "main")

    def attempt() -> int:
        with write_session(c.engine) as s:
            row = s.scalars(sa.select(Policy).where(Policy.run_id == c.run_id, Policy.name == name)).first()
            if row is None:
                row = registry.register_policy(s, c.run_id, name, **policy)
            if row.id not in registry.member_ids(s, population_id):
                registry.add_member(s, population_id, row.id)
            return row.id

    return with_retry(attempt)


def stage3_population_id(c: Any) -> int:
    with read_session(c.engine) as s:
        population = registry.find_population(s, c.config.stage3.population, run=c.config.run.name)
        if population is None:
            raise UserError(f"run {c.config.run.name!r} has no population {c.config.stage3.population!r}")
        return population.id


def job_pace(c: Any, t: Training) -> dict[str, Any]:
    """What the training's heartbeat carries: its fraction done (a flat training's updates of its
    iterations; a high level's steps of its most, `max_steps`, which it may stop short of at its
    threshold), its steps, their rate over the last updates and the seconds left at it."""
    samples, steps = list(t.paces), int(t.last.get("env_steps", 0))
    rate = pace(samples, steps, None)["steps_per_s"]
    if t.kind == "train_high_level":
        total = c.config.high_level.max_steps
        fraction, eta = steps / total, pace(samples, steps, total)["eta_s"]
    else:
        iterations = c.config.train.iterations
        fraction = t.iteration / iterations
        per_update = (samples[-1][0] - samples[0][0]) / (len(samples) - 1) if len(samples) > 1 else None
        eta = None if per_update is None else per_update * (iterations - t.iteration)
    return {"progress": min(fraction, 0.99), "steps": steps, "steps_per_s": rate, "eta_s": eta}


def progress(t: Training) -> dict[str, Any]:
    """A training's generation, updates, steps and (best responses) its win rate against the
    mixture over the last update."""
    return {"job_id": t.job_id, "kind": t.kind, "stage": t.stage, "generation": t.generation,
            "updates": t.iteration, "env_steps": t.last.get("env_steps", 0), "win_rate": t.last.get("win_rate")}
