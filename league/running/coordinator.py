"""The Coordinator: one named Ray actor per run that keeps the league in the database.

Its constructor rebuilds everything from the database (a restarted actor only re-runs
``__init__``): the run and its population, and the jobs a dead incarnation left running, which
go back to the queue. Each ``step`` then plans the next stage when no job of the run is open
(`league.running.planner` over `league.running.snapshot`), claims queued jobs for idle workers, and records what
finished. Each kind of job starts and finishes in the module of its concern: matchups and Nash
averages in `league.running.evaluation_jobs` (a matchup's counts in one idempotent transaction,
`league.store.results.record_result`, keyed by job and seed), trainings in `league.running.training_jobs` (a
trained policy as a content-addressed checkpoint registered with its population membership),
Stage III refinements in `league.running.refinement`; `league.running.liveness` heartbeats the jobs and takes
back those of silent workers.

The stages (one flat-policy league, docs/numbers.md): train policy k by PPO against the
population's meta-strategy (self-play for the first); evaluate every cell of the matrix that has
fewer than ``episodes x seeds`` episodes, least-played first, from the evaluation's own budget;
solve the meta-game with the population's solver; repeat to the population size; Nash-average.

A worker process that dies fails its task; the job goes back to the queue (`league.store.jobs.fail`,
its attempt counted) and the worker, restarted by Ray, takes jobs again. Database errors are
retried with backoff (`league.store.db.with_retry`); one that outlasts the retries is raised from
``step`` as `DatabaseUnavailable`, and the job it concerned stays open in the database, to be
redone by the next Coordinator.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import ray
import sqlalchemy as sa
from ray.exceptions import RayError
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from league.running import evaluation_jobs, liveness, refinement, training_jobs
from league.running.config import COORDINATOR_PREFIX, LeagueConfig
from league.running.planner import plan
from league.running.population_files import import_members
from league.running.skill_pool import register_skill_pool
from league.running.snapshot import apply_decision, read_snapshot
from league.store import jobs, registry
from league.store.db import database_url, make_engine, read_session, upgrade, with_retry, write_session
from league.store.models import Job, Run
from sim.errors import UserError
from workers.population_file import member
from workers.rollout_worker import remote_worker

NAMESPACE = "hcsp"
KINDS = ("train_flat", "train_high_level", "seed_random", "refine_skill", "adopt_candidate", "matchup",
         "nash_average")
# how each kind of job starts: `league.running`'s `training_jobs`, `refinement` and `evaluation_jobs`
STARTS = {"matchup": evaluation_jobs.start_matchup, "train_flat": training_jobs.start_flat,
          "train_high_level": training_jobs.start_high_level, "seed_random": training_jobs.seed_random,
          "refine_skill": refinement.start_refine, "adopt_candidate": training_jobs.adopt_candidate,
          "nash_average": evaluation_jobs.nash_average}


def coordinator_name(run_name: str) -> str:
    return f"{COORDINATOR_PREFIX}{run_name}"


def open_engine(url: str | None, busy_timeout_s: float) -> sa.Engine:
    """`league.store.db.open_database` with the configured SQLite lock wait."""
    engine = make_engine(database_url(url), busy_timeout_ms=int(busy_timeout_s * 1000))
    with_retry(lambda: upgrade(engine))
    return engine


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
        self.training: training_jobs.Training | None = None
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
            liveness.heartbeat(self)
            liveness.probe_due(self)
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

    def node(self) -> str:
        """The id of the node this Coordinator runs on."""
        return ray.get_runtime_context().get_node_id()

    def worker_nodes(self, timeout_s: float = 30.0) -> list[dict[str, Any]]:
        """Where each worker runs (`RolloutWorker.node`); a worker that does not answer within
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

    def _plan(self) -> None:
        """Read the database's state, let the planner decide the next stage, and apply its
        decision (jobs, meta-strategy, run status) in the same transaction."""

        def attempt() -> str:
            with write_session(self.engine) as s:
                snapshot = read_snapshot(s, self.config, self.run_id, self.population_id)
                decision = plan(self.config, snapshot)
                apply_decision(s, self.config, self.run_id, snapshot, decision)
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
            STARTS[job.kind](self, job)

    def _collect_ready(self, timeout_s: float) -> None:
        if not self.pending:
            return
        ready, _ = ray.wait(list(self.pending), num_returns=1, timeout=timeout_s)
        if ready:
            ready, _ = ray.wait(list(self.pending), num_returns=len(self.pending), timeout=0)
        for ref in ready:
            entry = self.pending.pop(ref, None)
            if entry is None:
                continue  # dropped by a result before it in this batch (a finished or failed training's collections)
            what, worker, job_id = entry
            try:
                value = ray.get(ref)
            except RayError as exc:
                liveness.failed(self, what, worker, job_id, exc)
                continue
            if what == "matchup":
                evaluation_jobs.matchup_done(self, worker, job_id, value)
            elif what == "probe":
                self.idle.add(worker)
            elif what == "refine":
                refinement.refine_done(self, worker, job_id, value)
            else:
                training_jobs.training_step(self, what, ref, value, job_id)

    def side(self, policy_id: int) -> Any:
        """An ObjectRef of the one-policy side [PolicyState or high-level spec] (a top-level
        argument, which Ray resolves before the task runs), loaded from the registered checkpoint
        once."""
        if policy_id not in self.states:
            with read_session(self.engine) as s:
                policy = registry.get_policy(s, policy_id)
                side = member(policy.kind, policy.checkpoint_path, policy.checkpoint_sha256, policy.meta)
            self.states[policy_id] = ray.put([side])
        return self.states[policy_id]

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
        """The training or the refinement in flight: its generation, updates, steps and win rate."""
        if self.training is None and self.refining is not None:
            return refinement.refine_progress(self)
        return None if self.training is None else training_jobs.progress(self.training)


def start(config: LeagueConfig, db_url: str) -> Any:
    """The run's Coordinator actor (named; restarted when its process dies, and calls to it are
    retried on the new one). It takes no CPU: the workers get the cores. It is pinned to the node
    that starts it (the head, under `ray job submit`), so that losing a worker node costs the run
    only that node's workers. (A soft affinity is not enough: Ray placed a zero-CPU actor on other
    nodes of a local cluster in 9 of 12 tries.)"""
    here = NodeAffinitySchedulingStrategy(node_id=ray.get_runtime_context().get_node_id(), soft=False)
    actor = ray.remote(num_cpus=0, max_restarts=-1, max_task_retries=-1)(Coordinator)
    return actor.options(name=coordinator_name(config.run.name), namespace=NAMESPACE,
                         scheduling_strategy=here).remote(config.model_dump(mode="json"), db_url)


def absolute_url(url: str | None) -> str:
    """The database URL with a SQLite path made absolute, so actors in other folders (a Ray job's
    working directory) open the same file."""
    resolved = database_url(url)
    parsed = sa.engine.make_url(resolved)
    if parsed.get_backend_name() == "sqlite" and parsed.database and parsed.database != ":memory:":
        return parsed.set(database=str(Path(parsed.database).resolve())).render_as_string(hide_password=False)
    return resolved
