"""Stage III in the league on a real local Ray and a real database: a Coordinator killed while a
refinement runs comes back, the refinement resumes from its folder, and the run ends with the
same skill pool versions as one never killed: the shipped pool, then SecPass grown by the refined
Set, with a Stage III high level built for it."""

from __future__ import annotations

import json
import uuid

import pytest
import sqlalchemy as sa
import torch

from league.evaluation.matrix import MatchCounts
from league.running.config import LeagueConfig
from league.running.planner import Snapshot, plan
from league.store.db import open_database, read_session
from league.store.models import Job, Policy, SkillPoolVersion
from league.store.registry import find_population, member_ids
from tests.league.running.test_coordinator import drive, kill_while, start, stop
from workers import highlevel

pytestmark = pytest.mark.usefixtures("ray_cluster")


def stage3_config(tmp_path, name: str, **stage3) -> LeagueConfig:
    return LeagueConfig.model_validate({
        "run": {"name": f"{name}-{uuid.uuid4().hex[:8]}", "artifacts": str(tmp_path / name)},
        "workers": {"rollout_workers": 2, "games_per_worker": 4},
        "population": {"name": "stage2", "kind": "high_level", "solver": "psro_nash", "size": 2},
        "high_level": {"rollout_steps": 50, "min_steps": 400, "max_steps": 800},
        "stage3": {"skills": ["set"], "updates": 3, "checkpoint_every": 1, "rollout_steps": 60, "games": 4,
                   "eval_episodes": 4, "threshold": 0.0, "stage1_episodes": 8, **stage3},
        "evaluation": {"episodes": 4, "seeds": 1, "budget_episodes": 100, "nash_average": False},
        "jobs": {"max_attempts": 5, "heartbeat_s": 0.5},
    })


def pool_versions(engine: sa.Engine, run_id: int) -> list[list[tuple[str, int, str, str]]]:
    """Each version's options as (role, option, skill, the filling policy's stage and skill)."""
    with read_session(engine) as s:
        versions = s.scalars(sa.select(SkillPoolVersion).where(SkillPoolVersion.run_id == run_id)
                             .order_by(SkillPoolVersion.version)).all()
        return [[(e.role, e.option, e.skill, f"{s.get(Policy, e.policy_id).stage}:{s.get(Policy, e.policy_id).skill}")
                 for e in v.entries] for v in versions]


def run_to_the_end(config: LeagueConfig, url: str) -> dict:
    coordinator = start(config, url)
    try:
        progress = drive(coordinator)
        assert progress["stage"] == "done", progress
        return progress
    finally:
        stop(coordinator)


def test_a_stage3_run_killed_while_refining_resumes_to_the_same_skill_pool(tmp_path, sqlite_url):

    from sim.options import DEFAULT_POOL

    engine = open_database(sqlite_url)
    config = stage3_config(tmp_path, "killed")
    coordinator = start(config, sqlite_url)
    try:
        # once the refinement has saved an update, the Coordinator (and the workers it owns) dies
        progress = kill_while(coordinator, engine, "refine_skill",
                              lambda p: (p.get("training") or {}).get("kind") == "refine_skill"
                              and (p["training"]["updates"] or 0) >= 1)
        assert progress["stage"] == "done", progress
    finally:
        stop(coordinator)
    run_id = progress["run_id"]
    # the versions a run never killed has: the shipped pool (stage 1 skills), then the same with
    # the refined Set (stage 3) as SecPass's fourth option
    shipped = [(role, k, o.skill, f"1:{o.skill}") for role, head in zip(("FirstPass", "SecPass", "Att"),
                                                                       DEFAULT_POOL.heads, strict=True)
               for k, o in enumerate(head)]
    grown = sorted([*shipped, ("SecPass", 3, "set", "3:set")])
    assert pool_versions(engine, run_id) == [sorted(shipped), grown]
    with read_session(engine) as s:
        [refine] = s.scalars(sa.select(Job).where(Job.run_id == run_id, Job.kind == "refine_skill")).all()
        assert refine.state == "done" and refine.attempts == 2 and refine.result["kept"]
        stage3 = s.scalars(sa.select(Policy).where(Policy.run_id == run_id, Policy.kind == "high_level",
                                                   Policy.stage == 3)).one()
        _, manifest = highlevel.load(stage3.checkpoint_path)
        assert manifest["head_sizes"] == [6, 4, 4] and stage3.meta["skill_pool_version"] == 2
    # the refinement resumed where it stopped: every update once in its progress lines
    [folder] = (config.artifact_dir() / "stage3").iterdir()
    updates = [json.loads(line)["update"] for line in (folder / "progress.jsonl").read_text().splitlines()]
    assert updates == [1, 2, 3]
    engine.dispose()


def test_refinements_against_the_league_build_on_what_was_kept_before(tmp_path, sqlite_url):
    engine = open_database(sqlite_url)
    config = stage3_config(tmp_path, "league", skills=["set", "attack"], opponents="league", build_on_kept=True)
    progress = run_to_the_end(config, sqlite_url)
    with read_session(engine) as s:
        first, second = s.scalars(sa.select(Job).where(Job.run_id == progress["run_id"], Job.kind == "refine_skill")
                                  .order_by(Job.id)).all()
        stage2 = member_ids(s, find_population(s, "stage2", run=config.run.name).id)
    assert first.result["kept"] and second.result["kept"]  # threshold 0: both kept
    # each keeps its curve (steps, training win rate per update) and its skills on their Stage I tasks
    assert [x[0] for x in first.result["curve"]] == [60 * 4 * k for k in (1, 2, 3)]
    assert set(second.result["stage1"]) == {"attack"}  # the skill it refined; the kept Set it only played
    figures = second.result["stage1"]["attack"]
    assert figures["episodes"] == 8 and 0.0 <= figures["refined"] <= 1.0 and 0.0 <= figures["shipped"] <= 1.0
    # Attack sends the ball over: its legal hits landing in the other court, wherever they aimed
    assert figures["in_court"]["refined"] >= figures["refined"] and figures["in_court"]["shipped"] >= figures["shipped"]
    # the first plays Stage II alone; the second Stage II and the first's candidate, half each
    assert len(first.result["opponents"]) == len(stage2) == 2
    assert sum(o["weight"] for o in first.result["opponents"]) == pytest.approx(1.0)
    assert all(o["skills"] == [] for o in first.result["opponents"])
    *theirs, kept = second.result["opponents"]
    assert len(theirs) == len(stage2) and sum(o["weight"] for o in theirs) == pytest.approx(0.5)
    assert kept == {"kind": "high_level", "path": first.result["candidate"]["path"], "skills": ["set"],
                    "weight": pytest.approx(0.5)}
    # the second starts from the first's candidate: its drones play the kept Set, frozen, beside the
    # Attack it refines, and its candidate carries both
    candidate = second.result["candidate"]
    assert candidate["skills"]["set"] == first.result["candidate"]["skills"]["set"] and "attack" in candidate["skills"]
    _, manifest = highlevel.load(candidate["path"])
    assert manifest["meta"]["parent"] == first.result["candidate"]["path"]
    [folder] = [f for f in (config.artifact_dir() / "stage3").iterdir() if f.name.startswith("refine-attack")]
    meta = json.loads((folder / "evaluation.json").read_text())
    assert all(c["frozen"] == {"set": first.result["candidate"]["skills"]["set"]} for c in meta.values())
    engine.dispose()


def test_a_kept_serve_replaces_the_teams_network_and_ships_with_the_stage3_high_level(tmp_path, sqlite_url):
    from league.running.population_files import export_population
    from sim.options import DEFAULT_POOL
    from workers import checkpoint
    from workers.population_file import load_population_side

    engine = open_database(sqlite_url)
    config = stage3_config(tmp_path, "serve", skills=["serve"])
    progress = run_to_the_end(config, sqlite_url)
    run_id = progress["run_id"]
    with read_session(engine) as s:
        [refine] = s.scalars(sa.select(Job).where(Job.run_id == run_id, Job.kind == "refine_skill")).all()
        stage3 = s.scalars(sa.select(Policy).where(Policy.run_id == run_id, Policy.kind == "high_level",
                                                   Policy.stage == 3)).one()
    assert refine.result["kept"] and refine.result["skill_pool_version"] == 1  # no head grew
    assert len(pool_versions(engine, run_id)) == 1
    serve = refine.result["candidate"]["skills"]["serve"]
    assert stage3.meta["skills"] == {"serve": serve}
    _, manifest = highlevel.load(stage3.checkpoint_path)
    assert manifest["head_sizes"] == list(DEFAULT_POOL.head_sizes)
    refined, _, _ = checkpoint.load(serve, skill="serve")  # trained: it moved from the shipped Serve
    shipped, _, _ = checkpoint.load(checkpoint.shipped_checkpoint("serve"), skill="serve")
    assert any(not torch.equal(a, b) for a, b in zip(refined.actor.parameters(), shipped.actor.parameters(),
                                                     strict=True))
    # exported, the Stage III member carries its Serve; played from the file, its drones run it
    document = export_population(engine, "stage3", tmp_path / "shipped", run=config.run.name)
    [member] = document["members"]
    parts = document["training"]["parts"]  # all the training behind it: Stage II, the refinement, its own
    assert parts["refinements"] == refine.result["env_steps"] and parts["stage3"] == stage3.meta["env_steps"]
    assert parts["stage2"] > 0 and document["training"]["env_steps"] == sum(parts.values())
    assert set(member["skills"]) == {"serve"} and member["skills"]["serve"]["sha256"] == checkpoint.file_sha256(serve)
    _, [side], _ = load_population_side(tmp_path / "shipped" / "population.json")
    assert checkpoint.file_sha256(side["skills"]["serve"]) == checkpoint.file_sha256(serve)
    engine.dispose()


def test_a_kept_serve_that_grows_no_head_is_adopted_as_the_stage3_member_when_asked(tmp_path, sqlite_url):
    """`adopt_when_ungrown`: no new high level is trained; the Stage III member is the refinement's
    own candidate, its high level copy and refined Serve, exported and played as it is."""
    from league.running.population_files import export_population
    from workers import checkpoint
    from workers.population_file import load_population_side

    engine = open_database(sqlite_url)
    config = stage3_config(tmp_path, "adopt", skills=["serve"], adopt_when_ungrown=True)
    run_id = run_to_the_end(config, sqlite_url)["run_id"]
    with read_session(engine) as s:
        [refine] = s.scalars(sa.select(Job).where(Job.run_id == run_id, Job.kind == "refine_skill")).all()
        kinds = sorted({j.kind for j in s.scalars(sa.select(Job).where(Job.run_id == run_id))})
        [member] = member_ids(s, find_population(s, "stage3", run=config.run.name).id)
        adopted = s.get(Policy, member)
        adopted_meta, adopted_path = dict(adopted.meta), adopted.checkpoint_path
    assert "adopt_candidate" in kinds and kinds.count("train_high_level") == 1  # Stage II's only
    with read_session(engine) as s:
        assert not s.scalars(sa.select(Job).where(Job.run_id == run_id, Job.kind == "train_high_level",
                                                  Job.payload["stage"].as_integer() == 3)).all()
    candidate = refine.result["candidate"]
    assert checkpoint.file_sha256(adopted_path) == checkpoint.file_sha256(candidate["path"])
    assert adopted_meta["skills"] == candidate["skills"] and adopted_meta["adopted_from_job"] == refine.id
    assert adopted_meta["env_steps"] == 0 and adopted_meta["update"] == refine.result["best_update"]
    document = export_population(engine, "stage3", tmp_path / "shipped", run=config.run.name)
    assert document["training"]["parts"]["refinements"] == refine.result["env_steps"]
    _, [side], _ = load_population_side(tmp_path / "shipped" / "population.json")
    assert checkpoint.file_sha256(side["skills"]["serve"]) == checkpoint.file_sha256(candidate["skills"]["serve"])
    # the same candidate by `hcsp league export --candidate`, with the training behind it at its checkpoint
    from league.cli import main
    assert main(["league", "export", "--candidate", "--run", config.run.name, "--db", sqlite_url,
                 "--out", str(tmp_path / "candidate")]) == 0
    [entry] = json.loads((tmp_path / "candidate" / "population.json").read_text())["members"]
    assert entry["sha256"] == checkpoint.file_sha256(candidate["path"]) and sorted(entry["skills"]) == ["serve"]
    engine.dispose()


def test_a_kept_set_that_grows_the_pool_is_adopted_when_asked_and_plays_in_the_grown_pool(tmp_path, sqlite_url):
    """`adopt_when_grown`: the pool grew, yet no high level is trained over it; the member is the
    candidate (its high level copy of the shipped pool's heads, its drones running the refined Set),
    and it plays the Stage II population in the grown pool."""
    from league.running.population_files import export_population
    from workers import checkpoint
    from workers.population_file import load_population_side
    from workers.rollout import Rollouts

    engine = open_database(sqlite_url)
    config = stage3_config(tmp_path, "adopt-grown", skills=["set"], adopt_when_grown=True)
    run_id = run_to_the_end(config, sqlite_url)["run_id"]
    with read_session(engine) as s:
        [refine] = s.scalars(sa.select(Job).where(Job.run_id == run_id, Job.kind == "refine_skill")).all()
        stage3_training = s.scalars(sa.select(Job).where(Job.run_id == run_id, Job.kind == "train_high_level",
                                                         Job.payload["stage"].as_integer() == 3)).all()
        adopting = s.scalars(sa.select(Job).where(Job.run_id == run_id, Job.kind == "adopt_candidate")).all()
    assert refine.result["kept"] and len(pool_versions(engine, run_id)) == 2  # the pool grew
    assert len(adopting) == 1 and not stage3_training
    export_population(engine, "stage3", tmp_path / "shipped", run=config.run.name)
    _, [side], _ = load_population_side(tmp_path / "shipped" / "population.json")
    refined_set = refine.result["candidate"]["skills"]["set"]
    assert checkpoint.file_sha256(side["skills"]["set"]) == checkpoint.file_sha256(refined_set)
    export_population(engine, "stage2", tmp_path / "stage2", run=config.run.name)
    _, stage2, weights = load_population_side(tmp_path / "stage2" / "population.json")
    got = Rollouts(4).play([side], [1.0], stage2, weights, 4, seed=0)
    assert got["wins"] + got["draws"] + got["losses"] == 4
    engine.dispose()


def test_the_planner_refines_in_order_then_trains_over_the_grown_pool():
    config = LeagueConfig.model_validate({
        "run": {"name": "plan"}, "population": {"kind": "high_level", "size": 2},
        "stage3": {"skills": ["set", "attack"]}, "evaluation": {"episodes": 4, "seeds": 1, "nash_average": False}})
    counts = MatchCounts.from_results([1, 2], [(1, 2, 2, 0, 2)])  # the one cell played in full
    base = dict(failed=[], members=[1, 2], counts=counts, spent_episodes=4, strategy_ids=[1, 2], nash_done=False,
                population_id=1)
    first = plan(config, Snapshot(**base))
    assert (first.stage, first.jobs[0].kind, first.jobs[0].payload) == ("refine", "refine_skill", {"skills": ["set"]})
    second = plan(config, Snapshot(**base, refined=[(["set"], {"kept": False})]))
    assert second.jobs[0].payload == {"skills": ["attack"]}
    none_kept = plan(config, Snapshot(**base, refined=[(["set"], {"kept": False}), (["attack"], {"kept": False})]))
    assert none_kept.stage == "done"
    kept = plan(config, Snapshot(**base, refined=[(["set"], {"kept": True}), (["attack"], {"kept": False})]))
    assert (kept.stage, kept.jobs[0].kind, kept.jobs[0].payload) == ("stage3_train", "train_high_level",
                                                                      {"generation": 0, "stage": 3})
    done = plan(config, Snapshot(**base, refined=[(["set"], {"kept": True}), (["attack"], {})], stage3_members=[9]))
    assert done.stage == "done"
    # asked to adopt: a kept Serve alone grows no head, and its candidate is adopted; a kept Set still trains
    adopting = LeagueConfig.model_validate({**config.model_dump(), "stage3": {"skills": ["serve", "set"],
                                                                               "adopt_when_ungrown": True}})
    serve_kept = [(["serve"], {"kept": True, "skills": ["serve"]}), (["set"], {"kept": False, "skills": ["set"]})]
    assert plan(adopting, Snapshot(**base, refined=serve_kept)).jobs[0].kind == "adopt_candidate"
    training = LeagueConfig.model_validate({**config.model_dump(), "stage3": {"skills": ["serve", "set"]}})
    assert plan(training, Snapshot(**base, refined=serve_kept)).jobs[0].kind == "train_high_level"
    both_kept = [serve_kept[0], (["set"], {"kept": True, "skills": ["set"]})]
    assert plan(adopting, Snapshot(**base, refined=both_kept)).jobs[0].kind == "train_high_level"
    always = LeagueConfig.model_validate({**config.model_dump(), "stage3": {"skills": ["serve", "set"],
                                                                             "adopt_when_grown": True}})
    assert plan(always, Snapshot(**base, refined=both_kept)).jobs[0].kind == "adopt_candidate"
    assert plan(always, Snapshot(**base, refined=serve_kept)).jobs[0].kind == "train_high_level"
    together = LeagueConfig.model_validate({**config.model_dump(), "stage3": {"skills": ["set", "attack"],
                                                                               "all_at_once": True}})
    assert plan(together, Snapshot(**base)).jobs[0].payload == {"skills": ["set", "attack"]}


def test_a_refinement_needs_a_game_for_each_process_it_collects_in():
    import pydantic

    base = {"run": {"name": "plan"}, "population": {"kind": "high_level", "size": 2}}
    assert LeagueConfig.model_validate({**base, "stage3": {"skills": ["set"]}}).stage3.processes == 2
    with pytest.raises(pydantic.ValidationError, match="games 1 in processes 2: at least one game per process"):
        LeagueConfig.model_validate({**base, "stage3": {"skills": ["set"], "games": 1}})
    alone = LeagueConfig.model_validate({**base, "stage3": {"skills": ["set"], "games": 1, "processes": 1}})
    assert (alone.stage3.games, alone.stage3.processes) == (1, 1)


def test_a_run_starts_from_a_shipped_population(sqlite_url, tmp_path):
    from league.running.population_files import import_members
    from league.store.db import write_session
    from league.store.registry import create_population, create_run
    from sim.errors import UserError
    from workers import checkpoint
    from workers.population_file import read_population_file

    shipped = checkpoint.REPO / "checkpoints" / "league" / "stage2" / "population.json"
    engine = open_database(sqlite_url)
    with write_session(engine) as s:
        run = create_run(s, "imported")
        population = create_population(s, run.id, "stage2", "psro_nash")
        import_members(s, population, str(shipped), size=4)
        rows = [s.get(Policy, pid) for pid in member_ids(s, population.id)]
        with pytest.raises(UserError, match="more than population.size 3"):
            import_members(s, create_population(s, run.id, "small", "psro_nash"), str(shipped), size=3)
    _, document = read_population_file(shipped)
    assert [r.name for r in rows] == [m["name"] for m in document]
    assert rows[0].meta["builtin"] == "random" and rows[0].checkpoint_path is None
    for row in rows[1:]:
        assert (row.kind, row.stage) == ("high_level", 2)
        assert checkpoint.file_sha256(row.checkpoint_path) == row.checkpoint_sha256
    engine.dispose()
    bad = tmp_path / "population.json"
    bad.write_text(shipped.read_text().replace(document[1]["sha256"], "0" * 64))
    with pytest.raises(UserError, match="missing or its sha256 differs"):
        read_population_file(bad)


def test_a_headline_imported_by_start_from_plays_what_its_population_file_plays(sqlite_url):
    """A member with its own skills keeps them through `start_from`: the population's side in the
    database is the population file's side, and the two play the same points."""
    from league.running.matchup import resolve
    from league.running.population_files import import_members
    from league.store.db import write_session
    from league.store.registry import create_population, create_run
    from workers import checkpoint
    from workers.population_file import load_population_side
    from workers.rollout import Rollouts

    headline = checkpoint.REPO / "checkpoints" / "league" / "hcsp" / "population.json"
    engine = open_database(sqlite_url)
    with write_session(engine) as s:
        run = create_run(s, "imported-headline")
        population = create_population(s, run.id, "headline", "fsp")
        import_members(s, population, str(headline), size=2)
        [row] = [s.get(Policy, pid) for pid in member_ids(s, population.id)]
        assert row.stage == 3 and set(row.meta["skills"]) == {"attack", "pass", "serve", "set"}
    imported = resolve("headline", lambda: engine)
    _, shipped, weights = load_population_side(headline)
    assert imported.states == shipped and imported.weights == weights
    rollouts = Rollouts(8)
    played = [rollouts.play(side, [1.0], [{"kind": "bot"}], [1.0], episodes=8, seed=5) for side in
              (imported.states, shipped)]
    assert [(p["wins"], p["draws"], p["losses"], p["fault_counts"]) for p in played] == \
        [(p["wins"], p["draws"], p["losses"], p["fault_counts"]) for p in reversed(played)]
    over_shipped = rollouts.play([{"kind": "high_level", "path": shipped[0]["path"]}], [1.0], [{"kind": "bot"}], [1.0],
                                 episodes=8, seed=5)
    assert over_shipped["fault_counts"] != played[0]["fault_counts"]  # its own skills matter to what it plays
    engine.dispose()
