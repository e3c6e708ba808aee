"""Stage II in the league on a real local Ray and a real database: a population of high levels
starts from the random one, grows by best responses trained against its meta-strategy, is
evaluated from both sides and Nash-averaged; the skill pool is in the database by sha256; a
Coordinator killed while a best response trains comes back and finishes the run."""

from __future__ import annotations

import uuid

import pytest
import sqlalchemy as sa

from league.running.config import LeagueConfig
from league.running.population_files import export_population
from league.running.skill_pool import head_sizes
from league.store.db import open_database, read_session
from league.store.models import Job, MatchResult, NashEvaluation, Policy
from league.store.registry import (
    PoolOption,
    add_skill_pool_version,
    create_run,
    latest_meta_strategy,
    latest_skill_pool,
    member_ids,
)
from sim.errors import UserError
from tests.league.running.test_coordinator import kill_while, start, stop
from workers import checkpoint, highlevel
from workers.population_file import load_population_side, member
from workers.rollout import Rollouts

pytestmark = pytest.mark.usefixtures("ray_cluster")


def stage2_config(tmp_path) -> LeagueConfig:
    return LeagueConfig.model_validate({
        "run": {"name": f"stage2-{uuid.uuid4().hex[:8]}", "artifacts": str(tmp_path / "artifacts")},
        "workers": {"rollout_workers": 2, "games_per_worker": 4},
        "population": {"name": "high-level", "kind": "high_level", "solver": "psro_nash", "size": 3},
        "high_level": {"rollout_steps": 50, "min_steps": 400, "max_steps": 800},
        "evaluation": {"episodes": 4, "seeds": 1, "budget_episodes": 100},
        "jobs": {"max_attempts": 5, "heartbeat_s": 0.5},
    })


def test_a_high_level_population_grows_from_the_random_one_and_survives_a_killed_coordinator(tmp_path, sqlite_url):

    config = stage2_config(tmp_path)
    engine = open_database(sqlite_url)
    coordinator = start(config, sqlite_url)
    try:
        progress = kill_while(coordinator, engine, "train_high_level", lambda p: p["members"] >= 2)
        assert progress["stage"] == "done", progress
    finally:
        stop(coordinator)
    run_id = progress["run_id"]
    with read_session(engine) as s:
        jobs = s.scalars(sa.select(Job).where(Job.run_id == run_id)).all()
        policies = {p.id: p for p in s.scalars(sa.select(Policy).where(Policy.run_id == run_id))}
        population_id = next(iter(policies.values())).run.populations[0].id
        members = member_ids(s, population_id)
        strategy = latest_meta_strategy(s, population_id)
        pool = latest_skill_pool(s, run_id)
        entries = [(e.role, e.option, e.skill, e.policy_id) for e in pool.entries]
        results = s.scalars(sa.select(MatchResult).where(MatchResult.run_id == run_id)).all()
        nash = s.scalars(sa.select(NashEvaluation).where(NashEvaluation.run_id == run_id)).all()
    assert {j.state for j in jobs} == {"done"}
    assert sorted(j.kind for j in jobs if j.kind != "matchup") == ["nash_average", "seed_random", "train_high_level",
                                                                  "train_high_level"]
    # the population: the random high level, then two best responses, each the next one's parent
    random, first, second = (policies[m] for m in members)
    assert random.meta["builtin"] == "random" and random.checkpoint_path is None
    assert [p.kind for p in (random, first, second)] == ["high_level"] * 3 and {first.stage, second.stage} == {2}
    assert (first.parent_id, second.parent_id) == (random.id, first.id)
    for trained in (first, second):
        assert checkpoint.file_sha256(trained.checkpoint_path) == trained.checkpoint_sha256
        assert trained.checkpoint_path.endswith(f"{trained.checkpoint_sha256}.pt")
        _, manifest = highlevel.load(trained.checkpoint_path, head_sizes=(6, 3, 4))
        assert manifest["meta"]["skill_pool_version"] == 1 and 400 <= trained.meta["env_steps"] <= 800 + 400
        shipped = {e["skill"]: e["sha256"] for e in manifest["pool"]["skills"]}
        assert shipped["set"] == checkpoint.shipped_manifest()["skills"]["set"]["sha256"]
    # the skill pool: every option of the three heads, filled by a registered skill policy
    assert len(entries) == 6 + 3 + 4 and version_roles(entries) == {"FirstPass": 6, "SecPass": 3, "Att": 4}
    skill_rows = {policies[pid].skill: policies[pid] for *_, pid in entries}
    assert skill_rows["attack"].checkpoint_sha256 == checkpoint.shipped_manifest()["skills"]["attack"]["sha256"]
    # every cell played from both seatings' schedule, the meta-game solved over all members
    assert len(results) == 3 and {r.episodes for r in results} == {4}
    assert strategy.policy_ids == members and len(nash) == 1
    # 0 lost, 0 doubled: one result per matchup job, each equal to the job replayed here
    matchups = [j for j in jobs if j.kind == "matchup"]
    assert sorted(r.job_id for r in results) == sorted(j.id for j in matchups)
    replay = Rollouts(config.workers.games_per_worker, nthread=1)
    sides = {p.id: member(p.kind, p.checkpoint_path, p.checkpoint_sha256, p.meta) for p in (random, first, second)}
    by_job = {r.job_id: r for r in results}
    for job in matchups:
        p = job.payload
        out = replay.play([sides[p["a"]]], [1.0], [sides[p["b"]]], [1.0], p["episodes"], p["seed"])
        r = by_job[job.id]
        assert (r.wins, r.draws, r.losses) == (out["wins"], out["draws"], out["losses"]), f"job {job.id}"
    # shipped as a folder: population.json and the checkpoints, a side of eval matchup
    out_dir = tmp_path / "shipped"
    document = export_population(engine, "high-level", out_dir, run=config.run.name)
    assert [m.get("builtin") for m in document["members"]] == ["random", None, None]
    assert sum(m["weight"] for m in document["members"]) == pytest.approx(1.0)
    assert {e["skill"] for e in document["skill_pool"]} >= {"serve", "receive", "pass", "set", "attack", "goto"}
    label, members_, weights = load_population_side(out_dir / "population.json")
    assert members_[0] == {"kind": "random"} and weights == pytest.approx([m["weight"] for m in document["members"]])
    (out_dir / document["members"][1]["checkpoint"]).write_bytes(b"tampered")
    with pytest.raises(UserError, match="missing or its sha256 differs"):
        load_population_side(out_dir / "population.json")
    engine.dispose()


def version_roles(entries) -> dict[str, int]:
    roles: dict[str, int] = {}
    for role, *_ in entries:
        roles[role] = roles.get(role, 0) + 1
    return roles


def test_head_sizes_come_from_the_pool_version(sqlite_url):
    from league.store.db import write_session

    engine = open_database(sqlite_url)
    with write_session(engine) as s:
        run = create_run(s, "grown")
        options = [PoolOption(role, k, "goto") for role, n in (("FirstPass", 6), ("SecPass", 4), ("Att", 4))
                   for k in range(n)]
        version = add_skill_pool_version(s, run.id, options)
        assert head_sizes(version) == (6, 4, 4)
    assert head_sizes(None) == (6, 3, 4)
    engine.dispose()


def test_a_collection_ready_beside_the_last_update_is_left_unread(tmp_path, sqlite_url):
    """A high level's last update and the collection begun beside it can come back in the same
    `ray.wait`: the update finishes the training and drops the collection, which is then
    skipped, not looked up again. Here every best response ends at its first update."""
    import ray

    from league.running.coordinator import Coordinator

    config = stage2_config(tmp_path)
    config.high_level.min_steps = config.high_level.max_steps = 400  # one update of 400 steps
    c = Coordinator(config.model_dump(mode="json"), sqlite_url)
    try:
        for _ in range(2000):
            c.step(0.2)
            t = c.training
            if t is not None and t.kind == "train_high_level" and t.updating and t.collecting:
                break
        else:
            raise AssertionError(f"no update with a collection beside it: {c.progress()}")
        refs = list(c.pending)
        ray.wait(refs, num_returns=len(refs), timeout=300)  # the last update and the collections are all back
        c._collect_ready(1.0)
        assert c.training is None and not c.pending
        with read_session(c.engine) as s:
            job = s.get(Job, t.job_id)
        assert job.state == "done" and job.result["env_steps"] == 400, (job.state, job.error)
    finally:
        c.close()
