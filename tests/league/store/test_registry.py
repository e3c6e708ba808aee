"""Runs, policies, populations, meta-strategies and skill pool versions in the database."""

from __future__ import annotations

import pytest

from league.store.db import read_session, write_session
from league.store.errors import UnknownId
from league.store.models import Run
from league.store.registry import (
    PoolOption,
    add_member,
    add_skill_pool_version,
    create_population,
    get_policies,
    get_policy,
    latest_meta_strategy,
    latest_skill_pool,
    lineage,
    member_ids,
    record_meta_strategy,
    register_policy,
    set_run_status,
)
from sim.errors import UserError
from tests.league.seed import seed_policies

SHA = "ab" * 32


def test_policy_fields_and_lineage_round_trip(engine):
    run_id, (base,) = seed_policies(engine, 1)
    with write_session(engine) as session:
        child = register_policy(
            session,
            run_id,
            "set-v2",
            "skill",
            skill="set",
            role="SecPass",
            stage=3,
            parent_id=base,
            checkpoint_path="checkpoints/ab/abab.pt",
            checkpoint_sha256=SHA,
            meta={"steps": 4096},
        )
    with read_session(engine) as session:
        loaded = get_policy(session, child.id)
        assert (loaded.kind, loaded.skill, loaded.role, loaded.stage) == ("skill", "set", "SecPass", 3)
        assert loaded.checkpoint_sha256 == SHA and loaded.meta == {"steps": 4096}
        assert loaded.created_at is not None
        assert [p.id for p in lineage(session, child.id)] == [child.id, base]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kind": "bot"}, "unknown policy kind 'bot'"),
        ({"kind": "skill", "checkpoint_sha256": "xyz"}, "'xyz' is not 64"),
        ({"kind": "skill", "parent_id": 999}, "unknown policy id 999"),
    ],
)
def test_bad_policy_fields_are_refused_naming_the_value(engine, kwargs, message):
    run_id, _ = seed_policies(engine, 0)
    with pytest.raises(UserError, match=message), write_session(engine) as session:
        register_policy(session, run_id, "p", **kwargs)


def test_unknown_policy_ids_are_all_named(engine):
    _, ids = seed_policies(engine, 2)
    with read_session(engine) as session, pytest.raises(UnknownId, match="unknown policy ids 77, 78"):
        get_policies(session, [ids[0], 78, 77])


def test_population_members_keep_their_order_and_meta_strategies_their_iteration(engine):
    run_id, ids = seed_policies(engine, 3)
    with write_session(engine) as session:
        population = create_population(session, run_id, "stage2", "psro_nash")
        for pid in reversed(ids):
            add_member(session, population.id, pid)
        record_meta_strategy(session, population.id, 0, "psro_nash", [0.2, 0.3, 0.5])
        record_meta_strategy(session, population.id, 1, "psro_nash", [0.0, 0.0, 1.0])
    with read_session(engine) as session:
        assert member_ids(session, population.id) == list(reversed(ids))
        latest = latest_meta_strategy(session, population.id)
        assert latest.iteration == 1 and latest.weights == [0.0, 0.0, 1.0]
        assert latest.policy_ids == list(reversed(ids))


@pytest.mark.parametrize(
    ("weights", "message"), [([0.5, 0.5], "2 weights but population"), ([0.5, 0.6, -0.1], "not a distribution")]
)
def test_meta_strategy_must_be_a_distribution_over_the_members(engine, weights, message):
    run_id, ids = seed_policies(engine, 3)
    with write_session(engine) as session:
        population = create_population(session, run_id, "p", "fsp")
        for pid in ids:
            add_member(session, population.id, pid)
    with pytest.raises(UserError, match=message), write_session(engine) as session:
        record_meta_strategy(session, population.id, 0, "fsp", weights)


def test_unknown_solver_for_a_population_is_named(engine):
    run_id, _ = seed_policies(engine, 0)
    with pytest.raises(UserError, match="unknown solver 'alpharank'"), write_session(engine) as session:
        create_population(session, run_id, "p", "alpharank")


def test_skill_pool_versions_count_up_and_hold_their_options(engine):
    run_id, ids = seed_policies(engine, 2)
    base = [PoolOption("SecPass", 0, "goto"), PoolOption("SecPass", 1, "set", ids[0])]
    with write_session(engine) as session:
        first = add_skill_pool_version(session, run_id, base)
        second = add_skill_pool_version(session, run_id, [*base, PoolOption("SecPass", 3, "set", ids[1])])
    assert (first.version, second.version) == (1, 2)
    with read_session(engine) as session:
        pool = latest_skill_pool(session, run_id)
        assert [(e.role, e.option, e.skill, e.policy_id) for e in pool.entries] == [
            ("SecPass", 0, "goto", None),
            ("SecPass", 1, "set", ids[0]),
            ("SecPass", 3, "set", ids[1]),
        ]


def test_a_finished_run_has_its_finish_time_and_a_resumed_one_loses_it(engine):
    """A run marked done or failed says when it finished; one that runs again has not finished."""
    from league.store.registry import create_run

    with write_session(engine) as s:
        run_id = create_run(s, "finishing").id
    for status, finished in (("running", False), ("done", True), ("running", False), ("failed", True)):
        with write_session(engine) as s:
            set_run_status(s, run_id, status)
        with read_session(engine) as s:
            run = s.get(Run, run_id)
            assert run.status == status and (run.finished_at is not None) == finished, (status, run.finished_at)
            if finished:
                assert run.finished_at >= run.created_at.replace(tzinfo=run.finished_at.tzinfo)
    with write_session(engine) as s, pytest.raises(UserError, match="'paused'.*created, running, done, failed"):
        set_run_status(s, run_id, "paused")
