"""The Coordinator: one named Ray actor per run that keeps the league in the database.

Its constructor rebuilds everything from the database (a restarted actor only re-runs
``__init__``): the run and its population, and the jobs a dead incarnation left running, which
go back to the queue. Each ``step`` then plans the next stage when no job of the run is open,
claims queued jobs for idle workers, and records what finished: a matchup's counts in one
idempotent transaction (`league.results.record_result`, keyed by job and seed), a trained
policy as a content-addressed checkpoint registered with its population membership.

The stages (one flat-policy league, docs/numbers.md): train policy k by PPO against the
population's meta-strategy (self-play for the first); evaluate every cell of the matrix that has
fewer than ``episodes x seeds`` episodes, least-played first, from the evaluation's own budget;
solve the meta-game with the population's solver; repeat to the population size; Nash-average.

A worker process that dies fails its task; the job goes back to the queue (`league.jobs.fail`,
its attempt counted) and the worker, restarted by Ray, takes jobs again. Database errors are
retried with backoff (`league.db.with_retry`); one that outlasts the retries is raised from
``step`` as `DatabaseUnavailable`, and the job it concerned stays open in the database, to be
redone by the next Coordinator.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

import ray
import sqlalchemy as sa
from ray.exceptions import RayError

from league import jobs, registry
from league.config import COORDINATOR_PREFIX, LeagueConfig
from league.db import database_url, make_engine, read_session, upgrade, with_retry, write_session
from league.matrix import load_counts
from league.models import Job, MatchResult, NashEvaluation, Policy, Run
from league.nash_averaging import evaluate
from league.planner import Snapshot, plan
from league.replays import matchup_replay, register_replay
from league.results import Side, record_result
from league.sides import member
from sim.errors import UserError
from sim.options import DEFAULT_POOL, SkillPool, grown_pool
from sim.spec import ROLES
from workers import checkpoint, flat
from workers.highlevel import HighLevelPolicy
from workers.highlevel import save_content_addressed as save_high_level
from workers.learner import HighLevelLearner, remote_learner
from workers.ppo import Rollout
from workers.rollout_worker import LIVENESS, remote_worker
from workers.stage2 import pool_identity

NAMESPACE = "hcsp"
KINDS = ("train_flat", "train_high_level", "seed_random", "refine_skill", "matchup", "nash_average")
PROBE_EVERY_S = 1.0  # how often to ask a failed worker whether it is back


def coordinator_name(run_name: str) -> str:
    return f"{COORDINATOR_PREFIX}{run_name}"


def open_engine(url: str | None, busy_timeout_s: float) -> sa.Engine:
    """`league.db.open_database` with the configured SQLite lock wait."""
    engine = make_engine(database_url(url), busy_timeout_ms=int(busy_timeout_s * 1000))
    with_retry(lambda: upgrade(engine))
    return engine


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


class Coordinator:
    def __init__(self, config: dict[str, Any], db_url: str | None) -> None:
        self.config = LeagueConfig.model_validate(config)
        self.engine = open_engine(db_url, self.config.database.busy_timeout_s)
        self.name = coordinator_name(self.config.run.name)
        self.artifacts = self.config.artifact_dir().resolve()
        self.run_id, self.population_id = self._run_and_population()
        self.requeued = self._requeue_orphans()
        w = self.config.workers
        worker_class = remote_worker(w.cpus_per_worker)
        self.workers = [worker_class.remote(w.games_per_worker, nthread=w.cpus_per_worker)
                        for _ in range(w.rollout_workers)]
        self.idle = set(range(len(self.workers)))
        self.pending: dict[Any, tuple[str, int | None, int | None]] = {}  # ref -> (what, worker, job id)
        self.reprobe: dict[int, float] = {}  # worker -> when to ask again whether it is back
        self.liveness: dict[int, Any] = {}  # worker -> its liveness check out (`load` in the liveness group)
        self.matchups: dict[int, dict[str, Any]] = {}  # job id -> payload
        self.training: Training | None = None
        self.refining: dict[str, Any] | None = None  # the refine_skill job in flight: job id, worker, folder
        self.learner: Any = None
        self.states: dict[int, Any] = {}  # policy id -> ObjectRef of [its PolicyState]
        self.started = time.monotonic()
        self.env_steps = 0
        self.episodes = 0
        self.completed = 0  # jobs this incarnation finished
        self.last_heartbeat = 0.0
        self.stage = "train"
        self.finished = False
        self.error: str | None = None

    # ------------------------------------------------------------------------ state from the DB
    def _run_and_population(self) -> tuple[int, int]:
        def attempt() -> tuple[int, int]:
            with write_session(self.engine) as s:
                run = s.scalars(sa.select(Run).where(Run.name == self.config.run.name)).first()
                if run is None:
                    run = registry.create_run(s, self.config.run.name, self.config.model_dump(mode="json"))
                    p = self.config.population
                    main = registry.create_population(s, run.id, p.name, p.solver)
                    if p.kind == "high_level":
                        register_skill_pool(s, run.id)
                    if p.start_from:
                        import_members(s, main, p.start_from, p.size)
                    if self.config.stage3.skills:
                        registry.create_population(s, run.id, self.config.stage3.population, p.solver)
                if run.status != "done":
                    registry.set_run_status(s, run.id, "running")
                population = next((p for p in run.populations if p.name == self.config.population.name), None)
                if population is None:
                    raise UserError(f"run {run.name!r} has no population {self.config.population.name!r}; "
                                    f"it has {[p.name for p in run.populations]}")
                return run.id, population.id

        return with_retry(attempt)

    def _requeue_orphans(self) -> list[int]:
        """Jobs of this run left running by a previous Coordinator (only one lives per run)."""
        with read_session(self.engine) as s:
            running = s.execute(sa.select(Job.id, Job.worker).where(Job.run_id == self.run_id,
                                                                   Job.state == "running")).all()
        for job_id, worker in running:
            jobs.fail(self.engine, job_id, worker, "its Coordinator stopped while it ran")
        return [job_id for job_id, _ in running]

    # ------------------------------------------------------------------------------- the loop
    def step(self, timeout_s: float = 1.0) -> dict[str, Any]:
        """Plan, hand out jobs, wait up to ``timeout_s`` for results and record them; returns
        the progress."""
        if not self.finished:
            self._heartbeat()
            self._probe_due()
            # (a worker's probe does not hold the plan back: one that cannot come back, its node
            # gone for good, would otherwise stop the run while the others stand idle)
            if (not self._tasks_in_flight() and self.training is None and self.refining is None
                    and not self._open_jobs()):
                self._plan()
            self._dispatch()
            self._collect_ready(timeout_s)
        return self.progress()

    def pid(self) -> int:
        return os.getpid()

    def close(self) -> None:
        """Stop this Coordinator's actors (they die with it anyway when it runs as an actor)."""
        if self.learner is not None:
            ray.kill(self.learner, no_restart=True)
        for worker in self.workers:
            ray.kill(worker, no_restart=True)
        self.engine.dispose()

    def assignments(self) -> dict[int, int]:
        """Matchup jobs in flight: job id -> the index of the worker playing it."""
        return {job_id: worker for what, worker, job_id in self.pending.values() if what == "matchup"}

    def worker_nodes(self, timeout_s: float = 30.0) -> list[dict[str, Any]]:
        """Where each worker runs (`Rollouts.node`); a worker that does not answer within
        `timeout_s`, or is restarting (waiting for a node with a free CPU), has node_id and pid None."""
        refs = [w.node.remote() for w in self.workers]
        ready = set(ray.wait(refs, num_returns=len(refs), timeout=timeout_s)[0])

        def placed(ref) -> dict[str, Any]:
            try:
                if ref in ready:
                    return ray.get(ref)
            except RayError:
                pass
            return {"node_id": None, "pid": None}

        return [placed(ref) for ref in refs]

    def _tasks_in_flight(self) -> bool:
        """Whether a job's task is still out (probes of workers coming back do not count)."""
        return any(what != "probe" for what, _, _ in self.pending.values())

    def _open_jobs(self) -> int:
        with read_session(self.engine) as s:
            return s.scalar(sa.select(sa.func.count()).select_from(Job).where(
                Job.run_id == self.run_id, Job.state.in_(("queued", "running")))) or 0

    def _heartbeat(self) -> None:
        """Heartbeat the jobs whose workers all answered their last liveness check, and take back
        those that stayed silent for `jobs.stale_s` (a dead or hung worker: it is restarted)."""
        if time.monotonic() - self.last_heartbeat < self.config.jobs.heartbeat_s:
            return
        self.last_heartbeat = time.monotonic()
        alive = self._answered_liveness()
        live = {j: {k} for what, k, j in self.pending.values() if what in ("matchup", "refine")}
        if self.training is not None:
            live[self.training.job_id] = set(range(len(self.workers)))
        for job_id, workers in live.items():
            if workers <= alive:
                jobs.heartbeat(self.engine, job_id, self.name)
        for job_id in jobs.requeue_stale(self.engine, timedelta(seconds=self.config.jobs.stale_s), run_id=self.run_id):
            self._take_back(job_id, live.get(job_id, set()) - alive)

    def _answered_liveness(self) -> set[int]:
        """The workers that answered their last liveness check; a new one goes to each of them and
        to every worker without one out."""
        out = list(self.liveness.values())
        ready = set(ray.wait(out, num_returns=len(out), timeout=0)[0]) if out else set()
        alive = {k for k, ref in self.liveness.items() if ref in ready}
        for k, worker in enumerate(self.workers):
            if k in alive or k not in self.liveness:
                self.liveness[k] = worker.load.options(concurrency_group=LIVENESS).remote()
        return alive

    def _take_back(self, job_id: int, silent: set[int]) -> None:
        """A job of ours that `league.jobs.requeue_stale` took back: its tasks are dropped and its
        silent workers restarted (each is idle again once it answers)."""
        refs = [ref for ref, (_, _, j) in self.pending.items() if j == job_id]
        if not refs:
            return
        what, worker, _ = self.pending[refs[0]]
        for ref in refs:
            del self.pending[ref]
        for k in silent:
            ray.kill(self.workers[k], no_restart=False)
            self.liveness.pop(k, None)
        self._abandon(what, worker, job_id)

    def _plan(self) -> None:
        """Read the database's state, let the planner decide the next stage, and apply its
        decision (jobs, meta-strategy, run status) in the same transaction."""
        c = self.config

        def attempt() -> str:
            with write_session(self.engine) as s:
                failed = s.execute(sa.select(Job.id, Job.kind, Job.error).where(
                    Job.run_id == self.run_id, Job.state == "failed")).all()
                members = registry.member_ids(s, self.population_id)
                strategy = registry.latest_meta_strategy(s, self.population_id)
                snapshot = Snapshot(
                    failed=[tuple(row) for row in failed], members=members, counts=load_counts(s, members),
                    spent_episodes=s.scalar(sa.select(sa.func.coalesce(sa.func.sum(MatchResult.episodes), 0))
                                            .where(MatchResult.run_id == self.run_id)),
                    strategy_ids=None if strategy is None else list(strategy.policy_ids),
                    nash_done=s.scalar(sa.select(NashEvaluation.id).where(NashEvaluation.run_id == self.run_id))
                    is not None,
                    population_id=self.population_id,
                    refined=[(list(job.payload["skills"]), dict(job.result or {})) for job in s.scalars(
                        sa.select(Job).where(Job.run_id == self.run_id, Job.kind == "refine_skill",
                                             Job.state == "done").order_by(Job.id))],
                    stage3_members=self._stage3_members(s))
                decision = plan(c, snapshot)
                for job in decision.jobs:
                    jobs.enqueue(s, job.kind, job.payload, run_id=self.run_id, priority=job.priority,
                                 max_attempts=c.jobs.max_attempts)
                if decision.strategy is not None:
                    registry.record_meta_strategy(s, self.population_id, len(members), c.population.solver,
                                                  decision.strategy)
                if decision.status is not None:
                    registry.set_run_status(s, self.run_id, decision.status)
                if decision.error is not None:
                    self.error = decision.error
                return decision.stage

        stage = with_retry(attempt)
        if stage == "solved":
            stage = with_retry(attempt)
        self.stage = stage
        self.finished = stage in ("done", "failed")

    def _dispatch(self) -> None:
        while self.idle and self.training is None and self.refining is None:
            everyone_idle = len(self.idle) == len(self.workers)
            kinds = KINDS if everyone_idle else ("matchup", "nash_average")
            job = jobs.claim(self.engine, self.name, kinds)
            if job is None:
                return
            if job.run_id != self.run_id:
                raise UserError(f"job {job.id} of run {job.run_id} was claimed by run {self.run_id}'s Coordinator: "
                                f"run one league at a time per database")
            if job.kind == "matchup":
                self._start_matchup(job)
            elif job.kind == "train_flat":
                self._start_training(job)
            elif job.kind == "train_high_level":
                self._start_high_level_training(job)
            elif job.kind == "seed_random":
                self._seed_random(job)
            elif job.kind == "refine_skill":
                self._start_refine(job)
            else:
                self._nash_average(job)

    def _collect_ready(self, timeout_s: float) -> None:
        if not self.pending:
            return
        ready, _ = ray.wait(list(self.pending), num_returns=1, timeout=timeout_s)
        if ready:
            ready, _ = ray.wait(list(self.pending), num_returns=len(self.pending), timeout=0)
        for ref in ready:
            what, worker, job_id = self.pending.pop(ref)
            try:
                value = ray.get(ref)
            except RayError as exc:
                self._failed(what, worker, job_id, exc)
                continue
            if what == "matchup":
                self._matchup_done(worker, job_id, value)
            elif what == "probe":
                self.idle.add(worker)
            elif what == "refine":
                self._refine_done(worker, job_id, value)
            else:
                self._training_step(what, ref, value)

    def _probe(self, worker: int) -> None:
        """Take a worker back once it answers: after a failure it may be restarting, and a job
        handed to it meanwhile would fail again and spend an attempt for nothing."""
        self.pending[self.workers[worker].load.remote()] = ("probe", worker, None)

    def _probe_due(self) -> None:
        for worker, when in list(self.reprobe.items()):
            if time.monotonic() >= when:
                del self.reprobe[worker]
                self._probe(worker)

    # ---------------------------------------------------------------------------- matchups
    def _side(self, policy_id: int) -> Any:
        """An ObjectRef of the one-policy side [PolicyState or high-level spec] (a top-level
        argument, which Ray resolves before the task runs), loaded from the registered checkpoint
        once."""
        if policy_id not in self.states:
            with read_session(self.engine) as s:
                policy = registry.get_policy(s, policy_id)
                side = member(policy.kind, policy.checkpoint_path, policy.checkpoint_sha256, policy.meta)
            self.states[policy_id] = ray.put([side])
        return self.states[policy_id]

    def _start_matchup(self, job: Job) -> None:
        k = self.idle.pop()
        p = job.payload
        replay = matchup_replay(self.config, self.artifacts, job.id, p["a"], p["b"])
        ref = self.workers[k].play.remote(self._side(p["a"]), [1.0], self._side(p["b"]), [1.0],
                                          p["episodes"], p["seed"], replay)
        self.pending[ref] = ("matchup", k, job.id)
        self.matchups[job.id] = p

    def _matchup_done(self, worker: int, job_id: int, out: dict[str, Any]) -> None:
        p = self.matchups.pop(job_id)
        self.idle.add(worker)
        record_result(self.engine, Side(p["a"]), Side(p["b"]), seed=p["seed"], wins=out["wins"], draws=out["draws"],
                      losses=out["losses"], fault_counts=out["fault_counts"], job_id=job_id, run_id=self.run_id)
        for logged in out.get("replays", []):
            meta = logged["meta"]
            register_replay(self.engine, logged["path"], self.artifacts, metadata=meta,
                            duration_s=float(meta.get("time_s", 0.0)), run_id=self.run_id, job_id=job_id)
        jobs.finish(self.engine, job_id, self.name, {k: out[k] for k in ("wins", "draws", "losses", "env_steps")})
        self.env_steps += out["env_steps"]
        self.episodes += out["episodes"]
        self.completed += 1

    def _failed(self, what: str, worker: int | None, job_id: int | None, exc: Exception) -> None:
        cause = getattr(exc, "cause", None) or exc
        error = f"{type(cause).__name__}: {cause}"
        if what == "probe":
            self.reprobe[worker] = time.monotonic() + PROBE_EVERY_S
            return
        failed = self._abandon(what, worker, job_id)
        if failed is not None:
            jobs.fail(self.engine, failed, self.name, error)

    def _abandon(self, what: str, worker: int | None, job_id: int | None) -> int | None:
        """Forget a job in flight whose task failed or which was taken back; returns its id (None
        when a training job was already abandoned through another of its tasks)."""
        if what in ("matchup", "refine"):
            self.matchups.pop(job_id, None)
            if what == "refine":
                self.refining = None
            self._probe(worker)
            return job_id
        training = self.training
        if training is None:  # the training already failed through another of its tasks
            return None
        self.training = None
        if training.writer is not None:
            training.writer.close()
        for ref in [r for r, (kind, _, _) in self.pending.items() if kind in ("collect", "update")]:
            self.pending.pop(ref)
        ray.kill(training.learner, no_restart=True)  # whatever state it is in: the next job gets a fresh one
        self.learner = None
        for worker in range(len(self.workers)):  # each comes back when it answers (after its last collect)
            self._probe(worker)
        return training.job_id

    # ---------------------------------------------------------------------------- training
    def _start_training(self, job: Job) -> None:
        generation = int(job.payload["generation"])
        with read_session(self.engine) as s:
            members = registry.member_ids(s, self.population_id)
            strategy = registry.latest_meta_strategy(s, self.population_id)
        weights = list(strategy.weights) if strategy and strategy.policy_ids == members else []
        sides = [ray.get(self._side(pid))[0] for pid in members]
        opponents = ray.put(sides if weights else [])
        if self.learner is None:  # one learner process for every training job: starting one costs seconds
            self.learner = remote_learner().remote()
        start = sides[-1] if self.config.train.warm_start and sides else None
        self.learner.reset.remote(self.config.train.ppo.model_dump(), seed=self.config.run.seed + generation,
                                  start=start)
        self.training = Training(job.id, generation, self.learner, opponents, weights)
        self._collect(reset=True)

    def _collect(self, reset: bool) -> None:
        t = self.training
        state = t.learner.state.remote()
        self.idle.clear()
        h = self.config.high_level
        for k, worker in enumerate(self.workers):
            seed = self.config.run.seed + 1000 * t.generation + k
            if t.kind == "train_high_level":
                ref = worker.collect_high_level.remote(state, t.opponents, t.weights, h.rollout_steps,
                                                       seed + 100 * t.iteration, reset, h.reallocation,
                                                       h.win_reward, h.hit_reward, h.gamma)
            else:
                ref = worker.collect.remote(state, t.opponents, t.weights, self.config.train.rollout_steps, seed,
                                            reset)
            self.pending[ref] = ("collect", k, t.job_id)
            t.collecting.add(ref)
        t.collected = []

    def _training_step(self, what: str, ref: Any, value: dict[str, Any]) -> None:
        t = self.training
        if what == "collect":
            t.collecting.discard(ref)
            t.collected.append(ref)
            self.env_steps += value.env_steps if isinstance(value, Rollout) else value["env_steps"]
            if not t.collecting:
                self.pending[t.learner.update.remote(*t.collected)] = ("update", None, t.job_id)
            return
        t.iteration += 1
        t.last = value
        self._curve(t, value)
        if t.kind == "train_high_level":
            h = self.config.high_level
            steps, rate = value["env_steps"], value["win_rate"]
            joins = steps >= h.max_steps or (steps >= h.min_steps and rate is not None and rate >= h.threshold)
            if not joins:
                self._collect(reset=False)
                return
            self._finish_high_level_training(t, value)
            return
        if t.iteration < self.config.train.iterations:
            self._collect(reset=False)
            return
        self._finish_training(t, value)

    def _finish_training(self, t: Training, stats: dict[str, Any]) -> None:
        state = ray.get(t.learner.state.remote())
        path, sha = flat.save(state, self.artifacts, {"run": self.config.run.name, "generation": t.generation,
                                                      "env_steps": stats["env_steps"]})
        name = f"{self.config.population.name}-{t.generation}-job{t.job_id}"
        policy_id = self._register_member(name, kind="flat", stage=0, checkpoint_path=str(path), checkpoint_sha256=sha,
                                          meta={"generation": t.generation, "env_steps": stats["env_steps"],
                                                "job_id": t.job_id, "updates": stats["updates"],
                                                "wall_time_s": round(time.monotonic() - t.started, 1)})
        self._training_done(t, {"policy_id": policy_id, "checkpoint": str(path), "env_steps": stats["env_steps"]})

    def _training_done(self, t: Training, result: dict[str, Any]) -> None:
        """The training job is finished: its writer closed, the workers free again."""
        if t.writer is not None:
            t.writer.close()
        jobs.finish(self.engine, t.job_id, self.name, {**result, "curve": t.curve})
        self.training = None
        self.idle = set(range(len(self.workers)))
        self.completed += 1

    # ------------------------------------------------------------------ Stage II high levels
    def _start_high_level_training(self, job: Job) -> None:
        """A best response against the population's current meta-strategy (opponents drawn per point)."""
        generation = int(job.payload["generation"])
        stage = int(job.payload.get("stage", 2))
        with read_session(self.engine) as s:
            members = registry.member_ids(s, self.population_id)
            strategy = registry.latest_meta_strategy(s, self.population_id)
            pool = registry.latest_skill_pool(s, self.run_id)
            heads, refined = head_sizes(pool), refined_networks(s, pool)
        if not members or strategy is None or strategy.policy_ids != members:
            jobs.fail(self.engine, job.id, self.name, "a best response needs the population's meta-strategy")
            return
        opponents = [ray.get(self._side(pid))[0] for pid in members]
        parent, init = None, None
        if stage == 3:  # over the grown pool, against the Stage II population
            parent = self._stage2_leader(members, strategy.weights)
            if self.config.stage3.high_level_init == "copy_average":
                init = opponents[members.index(parent)]["path"]
        if self.learner is None:
            self.learner = remote_learner(cls=HighLevelLearner).remote()
        h = self.config.high_level
        self.learner.reset.remote(list(heads), {"lr": h.lr, "epochs": h.epochs, "minibatches": h.minibatches,
                                                "gamma": h.gamma}, seed=self.config.run.seed + generation + 100 * stage,
                                  refined=refined, init=init)
        self.training = Training(job.id, generation, self.learner, opponents, list(strategy.weights),
                                 kind="train_high_level", stage=stage, parent=parent)
        self._collect(reset=True)

    def _curve(self, t: Training, stats: dict[str, Any]) -> None:
        """The trained policy's learning curve: TensorBoard scalars in ARTIFACTS/tb/generationN
        (win rate against the mixture it trains against, per update, and the losses), through the
        one progress logger (`workers.progress.ProgressLog`; the progress line is the Coordinator's),
        and (environment steps, win rate) per update in the job's result, kept in the database."""
        from workers.progress import ProgressLog

        if t.writer is None:
            total = (self.config.high_level.max_steps if t.kind == "train_high_level"
                     else self.config.train.iterations * self.config.train.rollout_steps * self._games())
            t.writer = ProgressLog(None, "best_response", total, log=None, bar=False,
                                   tb=self.artifacts / "tb" / f"generation{t.generation}-job{t.job_id}", every=1)
        keys = ("win_rate", "mean_return", "policy_loss", "value_loss", "entropy", "approx_kl", "transitions")
        t.writer.record({k: stats[k] for k in keys if stats.get(k) is not None}, stats["env_steps"])
        t.curve.append([int(stats["env_steps"]), None if stats.get("win_rate") is None else
                        round(float(stats["win_rate"]), 4)])

    def _games(self) -> int:
        return self.config.workers.rollout_workers * self.config.workers.games_per_worker

    def _finish_high_level_training(self, t: Training, stats: dict[str, Any]) -> None:
        state = ray.get(t.learner.state.remote())
        policy = HighLevelPolicy(tuple(state["head_sizes"]))
        policy.load_state_dict(state["weights"])
        with read_session(self.engine) as s:
            pool = registry.latest_skill_pool(s, self.run_id)
            pool_version = None if pool is None else pool.version
            parent = (registry.member_ids(s, self.population_id) or [None])[-1]
        meta = {"run": self.config.run.name, "generation": t.generation, "env_steps": stats["env_steps"],
                "transitions": stats["transitions"], "updates": stats["updates"], "win_rate": stats["win_rate"],
                "wall_time_s": round(time.monotonic() - t.started, 1), "skill_pool_version": pool_version,
                "reallocation": self.config.high_level.reallocation}
        population_id, population_name = self.population_id, self.config.population.name
        if t.stage == 3:
            population_id, population_name = self._stage3_population_id(), self.config.stage3.population
            parent = t.parent
            meta["refined"] = state["refined"]
            meta["high_level_init"] = self.config.stage3.high_level_init
        path, sha = save_high_level(policy, self.artifacts, pool_identity(state["refined"]), meta)
        name = f"{population_name}-{t.generation}-job{t.job_id}"
        policy_id = self._register_member(name, kind="high_level", stage=t.stage, parent_id=parent,
                                          checkpoint_path=str(path), checkpoint_sha256=sha,
                                          meta={**meta, "job_id": t.job_id}, population_id=population_id)
        self._training_done(t, {"policy_id": policy_id, "checkpoint": str(path), "env_steps": stats["env_steps"],
                                "win_rate": stats["win_rate"]})

    def _seed_random(self, job: Job) -> None:
        """The population's first member: a uniformly random legal high level (no training)."""
        with read_session(self.engine) as s:
            pool = registry.latest_skill_pool(s, self.run_id)
        name = f"{self.config.population.name}-0-random"
        policy_id = self._register_member(name, kind="high_level", stage=2, meta={
            "builtin": "random", "generation": 0, "skill_pool_version": None if pool is None else pool.version})
        jobs.finish(self.engine, job.id, self.name, {"policy_id": policy_id})
        self.completed += 1

    def _register_member(self, name: str, population_id: int | None = None, **policy: Any) -> int:
        """Registers a policy (once: a redone job finds the policy its first attempt registered) and
        makes it a member of the population (the run's main one by default)."""
        population_id = population_id or self.population_id

        def attempt() -> int:
            with write_session(self.engine) as s:
                row = s.scalars(sa.select(Policy).where(Policy.run_id == self.run_id, Policy.name == name)).first()
                if row is None:
                    row = registry.register_policy(s, self.run_id, name, **policy)
                if row.id not in registry.member_ids(s, population_id):
                    registry.add_member(s, population_id, row.id)
                return row.id

        return with_retry(attempt)

    # ------------------------------------------------------------------- Stage III co-self-play
    def _stage3_population_id(self) -> int:
        with read_session(self.engine) as s:
            population = registry.find_population(s, self.config.stage3.population, run=self.config.run.name)
            if population is None:
                raise UserError(f"run {self.config.run.name!r} has no population {self.config.stage3.population!r}")
            return population.id

    def _stage3_members(self, s: Any) -> list[int]:
        if not self.config.stage3.skills:
            return []
        population = registry.find_population(s, self.config.stage3.population, run=self.config.run.name)
        return [] if population is None else registry.member_ids(s, population.id)

    def _stage2_leader(self, members: list[int], weights: list[float]) -> int:
        """The Stage II high level Stage III starts from: the learned member of largest Nash weight."""
        with read_session(self.engine) as s:
            learned = [(w, pid) for pid, w in zip(members, weights, strict=True)
                       if registry.get_policy(s, pid).checkpoint_path is not None]
        if not learned:
            raise UserError("Stage III needs a learned Stage II high level; the population holds only built-in ones")
        return max(learned)[1]

    def _start_refine(self, job: Job) -> None:
        """One refinement (Algorithm 1's inner loop for the job's skills) on one worker, which
        resumes from its folder's last.pt when the job is redone."""
        skills = list(job.payload["skills"])
        with read_session(self.engine) as s:
            members = registry.member_ids(s, self.population_id)
            strategy = registry.latest_meta_strategy(s, self.population_id)
        if not members or strategy is None or strategy.policy_ids != members:
            jobs.fail(self.engine, job.id, self.name, "a refinement needs the Stage II population's meta-strategy")
            return
        try:
            leader = self._stage2_leader(members, list(strategy.weights))
        except UserError as exc:
            jobs.fail(self.engine, job.id, self.name, str(exc))
            return
        opponents = [ray.get(self._side(pid))[0] for pid in members]
        c, h = self.config.stage3, self.config.high_level
        out = self.artifacts / "stage3" / f"refine-{'-'.join(skills)}-job{job.id}"
        k = self.idle.pop()
        kwargs = {"skills": skills, "high_level": opponents[members.index(leader)]["path"], "opponents": opponents,
                  "weights": list(strategy.weights), "updates": c.updates, "checkpoint_every": c.checkpoint_every,
                  "out": str(out), "rollout_steps": c.rollout_steps, "seed": self.config.run.seed + 7 * job.id,
                  "kl_coef": c.kl_coef, "ppo": {"actor_lr": c.actor_lr, "critic_lr": c.critic_lr},
                  "high_level_ppo": {"lr": h.lr, "epochs": h.epochs, "minibatches": h.minibatches, "gamma": h.gamma},
                  "win_reward": h.win_reward, "hit_reward": h.hit_reward, "eval_episodes": c.eval_episodes,
                  "eval_seeds": c.eval_seeds, "threshold": c.threshold}
        self.pending[self.workers[k].refine.remote(c.games, kwargs)] = ("refine", k, job.id)
        self.refining = {"job_id": job.id, "worker": k, "out": out, "skills": skills, "parent": leader}

    def _refine_done(self, worker: int, job_id: int, result: dict[str, Any]) -> None:
        """Registers the best checkpoint's refined skills (kind skill, stage 3, their shipped skill
        as parent) and, when it passed the threshold, the grown skill pool version."""
        self.refining = None
        self.idle.add(worker)
        best = result["best"]
        keys: dict[str, str] = {}

        def attempt() -> int | None:
            with write_session(self.engine) as s:
                ids = {}
                for skill, path in sorted(best["skills"].items()):
                    stored, sha = checkpoint.store_file(path, self.artifacts / "skills")
                    keys[skill] = refined_key(skill, sha)
                    parent = s.scalars(sa.select(Policy).where(Policy.run_id == self.run_id,
                                                               Policy.name == f"skill-{skill}")).first()
                    name = f"skill-{keys[skill]}"
                    row = s.scalars(sa.select(Policy).where(Policy.run_id == self.run_id, Policy.name == name)).first()
                    if row is None:
                        row = registry.register_policy(
                            s, self.run_id, name, "skill", skill=skill, stage=3,
                            parent_id=None if parent is None else parent.id, checkpoint_path=str(stored),
                            checkpoint_sha256=sha, meta={"job_id": job_id, "win_rate": best["win_rate"],
                                                         "update": best["update"], "kept": result["kept"]})
                    ids[skill] = row.id
                if not result["kept"]:
                    return None
                pool = registry.latest_skill_pool(s, self.run_id)
                if any(e.policy_id in ids.values() for e in pool.entries):  # a redone job: grown already
                    return pool.version
                new = [(skill, ids[skill], keys[skill]) for skill in ids]
                return grow_skill_pool(s, self.run_id, pool, new).version

        version = with_retry(attempt)
        jobs.finish(self.engine, job_id, self.name, {
            "skills": sorted(best["skills"]), "kept": result["kept"], "best_win_rate": best["win_rate"],
            "best_update": best["update"], "keys": keys, "skill_pool_version": version,
            "threshold": result["threshold"], "env_steps": result["env_steps"],
            "checkpoints": [{"update": r["update"], "win_rate": r["win_rate"]} for r in result["checkpoints"]]})
        self.env_steps += result["env_steps"]
        self.completed += 1

    # ------------------------------------------------------------------------- Nash average
    def _nash_average(self, job: Job) -> None:
        """Nash-average a population's members (the payload's, as `league.requests` queues it)."""
        population_id = int(job.payload.get("population_id", self.population_id))
        try:
            with read_session(self.engine) as s:
                members = registry.member_ids(s, registry.get_population(s, population_id).id)
            result = evaluate(self.engine, members, [population_id], run_id=self.run_id, job_id=job.id)
        except UserError as exc:
            jobs.fail(self.engine, job.id, self.name, str(exc))
            return
        jobs.finish(self.engine, job.id, self.name, {"nash_evaluation_id": result.id, "weights": result.weights})
        self.completed += 1

    # ----------------------------------------------------------------------------- progress
    def progress(self) -> dict[str, Any]:
        with read_session(self.engine) as s:
            by_state = dict(s.execute(sa.select(Job.state, sa.func.count()).where(Job.run_id == self.run_id)
                                      .group_by(Job.state)).all())
            members = len(registry.member_ids(s, self.population_id))
        elapsed = time.monotonic() - self.started
        n, seeds = self.config.population.size, self.config.evaluation.seeds
        open_jobs = by_state.get("queued", 0) + by_state.get("running", 0)
        # jobs still to come: per missing member a training and its new cells' matchups, then the Nash average
        future = sum(1 + g * seeds for g in range(members + (self.stage == "train"), n))
        future += int(self.config.evaluation.nash_average and self.stage != "done" and self.stage != "nash_average")
        rate = self.episodes / elapsed if elapsed > 0 else 0.0
        per_job = elapsed / self.completed if self.completed else None
        eta = None if per_job is None else round(per_job * (open_jobs + future), 1)
        return {"run": self.config.run.name, "run_id": self.run_id, "stage": self.stage, "done": self.finished,
                "error": self.error,
                "members": members, "population_size": n,
                "jobs": {state: by_state.get(state, 0) for state in ("queued", "running", "done", "failed")},
                "episodes": self.episodes, "env_steps": self.env_steps, "episodes_per_s": round(rate, 2),
                "env_steps_per_s": round(self.env_steps / elapsed, 1) if elapsed > 0 else 0.0,
                "eta_s": 0.0 if self.finished else eta, "elapsed_s": round(elapsed, 1),
                "requeued_at_start": self.requeued, "training": self._training_progress()}

    def _training_progress(self) -> dict[str, Any] | None:
        """The training in flight: its generation, updates, steps and (best responses) its win
        rate against the mixture over the last update."""
        t = self.training
        if t is None and self.refining is not None:  # the refining worker writes its progress lines
            r, last = self.refining, {}
            history = r["out"] / "progress.jsonl"
            if history.exists():
                lines = history.read_text().splitlines()
                last = json.loads(lines[-1]) if lines else {}
            return {"job_id": r["job_id"], "kind": "refine_skill", "skills": r["skills"], "generation": 0,
                    "updates": last.get("update", 0), "of": self.config.stage3.updates,
                    "env_steps": last.get("steps", 0), "win_rate": last.get("win_rate")}
        if t is None:
            return None
        return {"job_id": t.job_id, "kind": t.kind, "stage": t.stage, "generation": t.generation,
                "updates": t.iteration, "env_steps": t.last.get("env_steps", 0), "win_rate": t.last.get("win_rate")}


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


def import_members(s: Any, population: Any, path: str, size: int) -> None:
    """The members of a shipped population.json, registered (kind high_level, stage 2, by their
    checkpoint and sha256 there) and added to `population` in their order."""
    from league.population_files import read_population_file

    _, members = read_population_file(path)
    if len(members) > size:
        raise UserError(f"population.start_from {path} has {len(members)} members, more than population.size {size}")
    for m in members:
        meta = {k: m[k] for k in ("steps", "wall_time_s") if k in m}
        meta.update({"env_steps": m.get("steps", 0), "win_rate": m.get("win_rate_when_joining"), "imported_from": path})
        if "builtin" in m:
            row = registry.register_policy(s, population.run_id, m["name"], "high_level", stage=2,
                                           meta={**meta, "builtin": m["builtin"]})
        else:
            row = registry.register_policy(s, population.run_id, m["name"], "high_level", stage=2,
                                           checkpoint_path=m["path"], checkpoint_sha256=m["sha256"], meta=meta)
        registry.add_member(s, population.id, row.id)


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


def start(config: LeagueConfig, db_url: str) -> Any:
    """The run's Coordinator actor (named; restarted when its process dies, and calls to it are
    retried on the new one). It takes no CPU: the workers get the cores."""
    actor = ray.remote(num_cpus=0, max_restarts=-1, max_task_retries=-1)(Coordinator)
    return actor.options(name=coordinator_name(config.run.name), namespace=NAMESPACE).remote(
        config.model_dump(mode="json"), db_url)


def absolute_url(url: str | None) -> str:
    """The database URL with a SQLite path made absolute, so actors in other folders (a Ray job's
    working directory) open the same file."""
    resolved = database_url(url)
    parsed = sa.engine.make_url(resolved)
    if parsed.get_backend_name() == "sqlite" and parsed.database and parsed.database != ":memory:":
        return parsed.set(database=str(Path(parsed.database).resolve())).render_as_string(hide_password=False)
    return resolved
