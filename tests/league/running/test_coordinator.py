"""The Coordinator on a real local Ray (the session's cluster) and a real database: a run goes
to the end with every result counted once, and survives a killed worker, a killed Coordinator,
a removed node and a locked database with exactly the counts an undisturbed run gives.

"Exactly": a matchup job is a pure function of its policies and seed (`workers.rollout`), so
each recorded result must equal the job replayed here, and no job may be recorded twice.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sqlite3
import threading
import time
import uuid
from typing import Any

import pytest
import sqlalchemy as sa

from league.running.config import LeagueConfig
from league.store.db import open_database, read_session
from league.store.errors import DatabaseUnavailable
from league.store.models import Job, MatchResult, NashEvaluation, Policy, Run
from league.store.registry import latest_meta_strategy, member_ids
from workers import flat
from workers.rollout import Rollouts

pytestmark = pytest.mark.usefixtures("ray_cluster")


def league_config(tmp_path, *, size: int = 2, episodes: int = 8, seeds: int = 1, workers: int = 2,
                  games: int = 4, busy_timeout_s: float = 30.0, stale_s: float = 60.0, iterations: int = 1,
                  resume_every_s: float = 120.0) -> LeagueConfig:
    return LeagueConfig.model_validate({
        "run": {"name": f"test-{uuid.uuid4().hex[:8]}", "artifacts": str(tmp_path / "artifacts")},
        "workers": {"rollout_workers": workers, "games_per_worker": games},
        "population": {"name": "flat", "solver": "psro_nash", "size": size},
        "train": {"iterations": iterations, "rollout_steps": 8,
                  "ppo": {"hidden": [32, 32], "minibatches": 2, "epochs": 1}},
        "evaluation": {"episodes": episodes, "seeds": seeds, "budget_episodes": 10_000},
        "jobs": {"max_attempts": 5, "heartbeat_s": 0.5, "stale_s": stale_s, "resume_every_s": resume_every_s},
        "database": {"busy_timeout_s": busy_timeout_s},
    })


def step(coordinator: Any, timeout_s: float = 0.5) -> dict[str, Any]:
    import ray

    return ray.get(coordinator.step.remote(timeout_s))


def drive(coordinator: Any, until=lambda p: p["done"], max_steps: int = 2000,
          max_s: float | None = None) -> dict[str, Any]:
    """Steps until `until` holds or the run is done; fails after `max_steps` steps or, where
    `max_s` is given, after `max_s` seconds instead (a step with nothing in flight returns at
    once, so a count of steps does not bound a wait for workers to start)."""
    deadline = None if max_s is None else time.monotonic() + max_s
    steps = 0
    while (steps < max_steps) if deadline is None else (time.monotonic() < deadline):
        progress = step(coordinator)
        steps += 1
        if until(progress) or progress["done"]:
            return progress
    raise AssertionError(f"no end after {steps} steps: {progress}")


def kill_while(coordinator: Any, engine: sa.Engine, kind: str, until) -> dict[str, Any]:
    """Drives the Coordinator until `until(progress)` holds while a `kind` job runs, SIGKILLs its
    process (with the workers it owns), checks the job is requeued by the next one, and drives
    that one to the run's end; returns the last progress."""
    import ray

    pid = ray.get(coordinator.pid.remote())
    progress = drive(coordinator, until=lambda p: until(p) and bool(running_jobs(engine, p["run_id"], kind)))
    [orphan] = running_jobs(engine, progress["run_id"], kind)
    os.kill(pid, signal.SIGKILL)
    assert step(coordinator)["requeued_at_start"] == [orphan]
    return drive(coordinator)


def running_jobs(engine: sa.Engine, run_id: int, kind: str | None = None) -> list[int]:
    with read_session(engine) as s:
        query = sa.select(Job.id).where(Job.run_id == run_id, Job.state == "running")
        if kind:
            query = query.where(Job.kind == kind)
        return list(s.scalars(query))


def check_exact(engine: sa.Engine, run_id: int, config: LeagueConfig) -> dict[str, Any]:
    """Every job done; one result per matchup job, equal to the job replayed; every cell of the
    matrix has exactly episodes x seeds episodes; one policy per population slot."""
    with read_session(engine) as s:
        jobs = s.scalars(sa.select(Job).where(Job.run_id == run_id).order_by(Job.id)).all()
        results = s.scalars(sa.select(MatchResult).where(MatchResult.run_id == run_id)).all()
        policies = s.scalars(sa.select(Policy).where(Policy.run_id == run_id)).all()
        population_id = policies[0].run.populations[0].id
        members = member_ids(s, population_id)
        strategy = latest_meta_strategy(s, population_id)
        nash = s.scalars(sa.select(NashEvaluation).where(NashEvaluation.run_id == run_id)).all()
    assert {j.state for j in jobs} == {"done"}, [(j.id, j.kind, j.state, j.error) for j in jobs]
    matchups = [j for j in jobs if j.kind == "matchup"]
    n = config.population.size
    assert len(policies) == n and len(members) == n
    assert len(matchups) == n * (n - 1) // 2 * config.evaluation.seeds
    assert sorted(r.job_id for r in results) == sorted(j.id for j in matchups)
    paths = {p.id: (p.checkpoint_path, p.checkpoint_sha256) for p in policies}
    replay = Rollouts(config.workers.games_per_worker)
    by_job = {r.job_id: r for r in results}
    for job in matchups:
        a, b, p = paths[job.payload["a"]], paths[job.payload["b"]], job.payload
        out = replay.play([flat.load(*a)], [1.0], [flat.load(*b)], [1.0], p["episodes"], p["seed"])
        r = by_job[job.id]
        assert (r.wins, r.draws, r.losses, r.fault_counts) == (out["wins"], out["draws"], out["losses"],
                                                               out["fault_counts"]), f"job {job.id}"
    cells: dict[tuple[int, int], int] = {}
    for r in results:
        key = tuple(sorted((r.side_a_policy_id, r.side_b_policy_id)))
        cells[key] = cells.get(key, 0) + r.episodes
    assert len(cells) == n * (n - 1) // 2
    assert set(cells.values()) == {config.evaluation.episodes * config.evaluation.seeds}
    assert strategy is not None and strategy.policy_ids == members
    assert len(nash) == 1
    return {"jobs": jobs, "results": results}


def start(config: LeagueConfig, url: str) -> Any:
    from league.running.coordinator import start as start_coordinator

    return start_coordinator(config, url)


def stop(coordinator: Any) -> None:
    import ray

    ray.kill(coordinator, no_restart=True)


@pytest.mark.parametrize("db", ["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def test_a_run_goes_to_the_end_with_every_result_counted_once(request, tmp_path, db):
    url = request.getfixturevalue(f"{db}_url")
    config = league_config(tmp_path, size=3)
    coordinator = start(config, url)
    try:
        progress = drive(coordinator)
        assert progress["stage"] == "done" and progress["error"] is None
        again = step(coordinator)  # a finished run plans nothing more
        assert again["jobs"] == progress["jobs"]
    finally:
        stop(coordinator)
    engine = open_database(url)
    check_exact(engine, progress["run_id"], config)
    with read_session(engine) as s:  # the run says when it finished (the API's /runs shows it)
        run = s.get(Run, progress["run_id"])
        assert run.status == "done" and run.finished_at is not None
    # started again, the run is already done: nothing is redone
    coordinator = start(config, url)
    try:
        assert drive(coordinator)["jobs"] == progress["jobs"]
    finally:
        stop(coordinator)
    engine.dispose()


def test_a_worker_killed_mid_job_has_its_job_redone_and_counted_once(tmp_path, sqlite_url):
    import ray

    config = league_config(tmp_path, episodes=60)
    engine = open_database(sqlite_url)
    coordinator = start(config, sqlite_url)
    try:
        pids = [w["pid"] for w in ray.get(coordinator.worker_nodes.remote())]
        progress = drive(coordinator, until=lambda p: bool(running_jobs(engine, p["run_id"], "matchup")))
        [(job_id, worker)] = ray.get(coordinator.assignments.remote()).items()
        os.kill(pids[worker], signal.SIGKILL)
        progress = drive(coordinator)
        assert progress["stage"] == "done"
    finally:
        stop(coordinator)
    jobs = {j.id: j for j in check_exact(engine, progress["run_id"], config)["jobs"]}
    assert jobs[job_id].attempts == 2 and jobs[job_id].error.startswith(("ActorDiedError", "ActorUnavailableError"))
    engine.dispose()


def test_a_hung_worker_has_its_job_taken_back_and_finished_by_another(tmp_path, sqlite_url):
    """A worker stopped mid-job (alive, not dead: SIGSTOP) answers no liveness check, so its job
    gets no heartbeat, goes back to the queue after jobs.stale_s and is played by the other
    worker; the stopped one is restarted. Counted once, as an undisturbed run."""
    import ray

    config = league_config(tmp_path, episodes=60, stale_s=3.0)
    engine = open_database(sqlite_url)
    coordinator = start(config, sqlite_url)
    stopped = None
    try:
        pids = [w["pid"] for w in ray.get(coordinator.worker_nodes.remote())]
        progress = drive(coordinator, until=lambda p: bool(running_jobs(engine, p["run_id"], "matchup")))
        [(job_id, worker)] = ray.get(coordinator.assignments.remote()).items()
        stopped = pids[worker]
        os.kill(stopped, signal.SIGSTOP)
        progress = drive(coordinator)
        assert progress["stage"] == "done"
        assert stopped not in {w["pid"] for w in ray.get(coordinator.worker_nodes.remote())}  # replaced
    finally:
        if stopped is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(stopped, signal.SIGCONT)
        stop(coordinator)
    jobs = {j.id: j for j in check_exact(engine, progress["run_id"], config)["jobs"]}
    assert jobs[job_id].attempts == 2 and jobs[job_id].error.startswith("no heartbeat from worker")
    engine.dispose()


def test_a_killed_coordinator_comes_back_and_resumes_from_the_database(tmp_path, sqlite_url):
    import ray

    config = league_config(tmp_path, seeds=2)
    engine = open_database(sqlite_url)
    coordinator = start(config, sqlite_url)
    try:
        first_pid = ray.get(coordinator.pid.remote())
        progress = drive(coordinator, until=lambda p: p["members"] >= 1 and bool(running_jobs(engine, p["run_id"])))
        [orphan] = running_jobs(engine, progress["run_id"])
        os.kill(first_pid, signal.SIGKILL)
        progress = step(coordinator)  # retried on the restarted actor, which rebuilt itself from the database
        assert ray.get(coordinator.pid.remote()) != first_pid
        assert progress["requeued_at_start"] == [orphan]
        progress = drive(coordinator)
        assert progress["stage"] == "done"
    finally:
        stop(coordinator)
    check_exact(engine, progress["run_id"], config)
    engine.dispose()


def test_a_training_killed_with_its_coordinator_goes_on_from_its_resume_file(tmp_path, sqlite_url):
    """The learner is saved after every update here: the redone job starts at the update its
    resume file holds, not at the first, and ends with the one curve of `iterations` updates.
    The workers collect beside each update (`[workers] overlap_updates`, the default)."""
    config = league_config(tmp_path, iterations=5, resume_every_s=1e-3)
    engine = open_database(sqlite_url)
    coordinator = start(config, sqlite_url)
    try:
        progress = kill_while(coordinator, engine, "train_flat",
                              lambda p: (p.get("training") or {}).get("updates", 0) >= 2)
        assert progress["stage"] == "done", progress
    finally:
        stop(coordinator)
    with read_session(engine) as s:
        trainings = s.scalars(sa.select(Job).where(Job.run_id == progress["run_id"], Job.kind == "train_flat")).all()
        done = [(j.result, j.attempts) for j in trainings]
    [(result, attempts)] = [(r, a) for r, a in done if "resumed_at" in r]  # the one the kill caught
    # its training time counts the process the kill ended (two updates or more) and the one after
    assert result["wall_time_s"] > result["wall_time_before_s"] > 0
    [resumed] = result["resumed_at"]
    assert 2 <= resumed < 5 and attempts == 2
    for other, _ in done:
        assert len(other["curve"]) == 5
        if "resumed_at" not in other:  # overlapped: every update after the first from a collection one behind
            assert other["stale_updates"] == 4
    assert result["stale_updates"] <= 5 - resumed - 1  # its first update after the restart was not
    steps = [point[0] for point in result["curve"]]
    per_update = config.train.rollout_steps * config.workers.rollout_workers * config.workers.games_per_worker
    assert steps == [per_update * k for k in range(1, 6)] and result["env_steps"] == 5 * per_update
    assert not list((tmp_path / "artifacts").rglob("resume/job*.pt"))  # gone once the job is done
    check_exact(engine, progress["run_id"], config)
    engine.dispose()


def add_a_node(ray_cluster) -> Any:
    from tests.ray_fixtures import free_port

    node = ray_cluster.add_node(num_cpus=1, dashboard_agent_listen_port=free_port())
    ray_cluster.wait_for_nodes()
    return node


def lose_node_mid_matchups(ray_cluster, node, coordinator: Any, engine: sa.Engine) -> None:
    """Checks that the Coordinator's 3 one-CPU workers fill `node` and the head, drives it until
    two matchups run, and removes `node` ungracefully."""
    import ray

    placed = ray.get(coordinator.worker_nodes.remote())
    assert node.node_id in {w["node_id"] for w in placed}  # 3 one-CPU workers fill both nodes
    assert ray.get(coordinator.node.remote()) == ray_cluster.head_node.node_id  # where it was started
    drive(coordinator, until=lambda p: len(running_jobs(engine, p["run_id"], "matchup")) >= 2)
    ray_cluster.remove_node(node, allow_graceful=False)


def test_a_node_removed_while_its_workers_play_is_survived(tmp_path, sqlite_url, ray_cluster):
    import ray

    from tests.ray_fixtures import free_port

    node = add_a_node(ray_cluster)
    config = league_config(tmp_path, workers=3, seeds=3, episodes=24)
    engine = open_database(sqlite_url)
    coordinator = start(config, sqlite_url)
    replacement = None
    try:
        lose_node_mid_matchups(ray_cluster, node, coordinator, engine)
        replacement = ray_cluster.add_node(num_cpus=1, dashboard_agent_listen_port=free_port())
        progress = drive(coordinator)
        assert progress["stage"] == "done"
        assert node.node_id not in {w["node_id"] for w in ray.get(coordinator.worker_nodes.remote())}
    finally:
        stop(coordinator)
        if replacement is not None:
            ray_cluster.remove_node(replacement)
    check_exact(engine, progress["run_id"], config)
    engine.dispose()


def test_a_node_lost_for_good_leaves_the_run_to_the_workers_left(tmp_path, sqlite_url, ray_cluster):
    """No node comes back (or the new one is lost too, as a loaded machine can make it): the worker
    that lived there waits for a CPU that never frees, and the others finish the run (a job its
    task left unanswered is taken back after `stale_s`)."""
    import ray

    node = add_a_node(ray_cluster)
    config = league_config(tmp_path, workers=3, seeds=3, episodes=24, stale_s=5.0)
    engine = open_database(sqlite_url)
    coordinator = start(config, sqlite_url)
    try:
        lose_node_mid_matchups(ray_cluster, node, coordinator, engine)
        progress = drive(coordinator, max_s=180.0)
        assert progress["stage"] == "done"
        assert progress["requeued_at_start"] == []  # the Coordinator lives on the head: not restarted
        placed = ray.get(coordinator.worker_nodes.remote(timeout_s=2.0))
        assert sum(w["node_id"] is None for w in placed) == 1  # still waiting for a CPU
    finally:
        stop(coordinator)
    check_exact(engine, progress["run_id"], config)
    engine.dispose()


def test_a_locked_database_is_retried_then_a_clear_error_and_nothing_is_lost(tmp_path, sqlite_url):
    import ray

    from league.running.coordinator import Coordinator

    config = league_config(tmp_path, seeds=4, busy_timeout_s=0.1)  # 4 matchup jobs, on 2 workers
    path = sa.engine.make_url(sqlite_url).database
    coordinator = Coordinator(config.model_dump(mode="json"), sqlite_url)
    lock = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
    engine = open_database(sqlite_url)

    def recorded() -> int:
        with read_session(engine) as s:
            return s.scalar(sa.select(sa.func.count()).select_from(MatchResult))

    def matchups_finished_in_flight() -> None:
        while not any(what == "matchup" for what, _, _ in coordinator.pending.values()):
            assert not coordinator.step(0.2)["done"]
        ray.wait(list(coordinator.pending), num_returns=len(coordinator.pending))

    try:
        # briefly locked: the result's write waits and retries with backoff, then goes through
        matchups_finished_in_flight()
        before = recorded()
        lock.execute("BEGIN IMMEDIATE")
        release = threading.Timer(1.0, lambda: lock.execute("ROLLBACK"))
        release.start()
        coordinator.step(0.2)
        release.join()
        assert recorded() > before
        # locked for longer than every retry: a clear error; the job stays open in the database
        matchups_finished_in_flight()
        before = recorded()
        lock.execute("BEGIN IMMEDIATE")
        with pytest.raises(DatabaseUnavailable, match="database is locked"):
            coordinator.step(0.2)
        lock.execute("ROLLBACK")
        assert recorded() == before
    finally:
        lock.close()
        coordinator.close()
    resumed = Coordinator(config.model_dump(mode="json"), sqlite_url)
    try:
        assert resumed.requeued  # what the failed Coordinator had running goes back to the queue
        while not resumed.step(0.2)["done"]:
            pass
    finally:
        resumed.close()
    check_exact(engine, resumed.run_id, config)
    engine.dispose()


@pytest.mark.postgres
def test_dropped_postgres_connections_are_retried_and_nothing_is_lost(tmp_path, postgres_url):
    tag = f"hcsp_drop_{uuid.uuid4().hex[:8]}"
    url = sa.engine.make_url(postgres_url).update_query_dict({"application_name": tag})
    url = url.render_as_string(hide_password=False)
    config = league_config(tmp_path, seeds=2)
    engine = open_database(url)
    admin = sa.create_engine(os.environ["HCSP_TEST_POSTGRES_URL"])
    coordinator = start(config, url)
    try:
        progress = drive(coordinator, until=lambda p: p["members"] >= 1)
        with admin.begin() as conn:  # every connection of this test's Coordinator and engine
            dropped = conn.execute(sa.text("SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
                                           "WHERE application_name = :tag"), {"tag": tag}).scalar()
        assert dropped >= 1
        progress = drive(coordinator)
        assert progress["stage"] == "done"
    finally:
        stop(coordinator)
        admin.dispose()
    check_exact(engine, progress["run_id"], config)
    engine.dispose()


def test_a_training_s_heartbeat_carries_its_fraction_steps_rate_and_time_left(tmp_path, sqlite_url):
    """While a flat training runs, its job's row moves: the fraction of its updates, its
    environment steps, their rate and the seconds left (the dashboard's progress bar reads them)."""
    config = league_config(tmp_path, iterations=6)
    engine = open_database(sqlite_url)
    coordinator = start(config, sqlite_url)
    per_update = config.train.rollout_steps * config.workers.rollout_workers * config.workers.games_per_worker
    seen = []

    def moving(p: dict[str, Any]) -> bool:
        if (p.get("training") or {}).get("updates", 0) < 3:
            return False
        with read_session(engine) as s:
            job = s.get(Job, p["training"]["job_id"])
            seen.append((job.state, job.progress, job.steps, job.steps_per_s, job.eta_s, job.id))
        return job.steps_per_s is not None and job.progress >= 3 / 6

    try:
        progress = drive(coordinator, until=moving)
        state, fraction, steps, rate, eta, job_id = seen[-1]
        assert state == "running" and 3 / 6 <= fraction < 1, seen
        assert steps >= 3 * per_update and steps % per_update == 0 and rate > 0 and eta > 0, seen
        progress = drive(coordinator)
        assert progress["stage"] == "done", progress
    finally:
        stop(coordinator)
    with read_session(engine) as s:
        job = s.get(Job, job_id)
        assert (job.state, job.progress) == ("done", 1.0)
    engine.dispose()
