"""Recording match results: validation, idempotency, and concurrent writers losing nothing."""

from __future__ import annotations

import pytest

from league.evaluation.matrix import load_counts
from league.store.db import read_session, write_session
from league.store.errors import UnknownId
from league.store.jobs import enqueue
from league.store.models import MatchResult
from league.store.registry import add_member, create_population
from league.store.results import Side, record_result
from sim.errors import UserError
from tests.league.seed import seed_policies

WRITERS = 8
RESULTS_PER_WRITER = 500


def _job(engine) -> int:
    with write_session(engine) as session:
        return enqueue(session, "play_matchup").id


def test_the_same_result_twice_counts_once(engine):
    _, (a, b) = seed_policies(engine, 2)
    job = _job(engine)
    first = record_result(engine, Side(a), Side(b), seed=7, wins=3, draws=1, losses=1, job_id=job)
    again = record_result(engine, Side(a), Side(b), seed=7, wins=3, draws=1, losses=1, job_id=job)
    other_seed = record_result(engine, Side(a), Side(b), seed=8, wins=0, draws=0, losses=5, job_id=job)
    assert (first, again, other_seed) == (True, False, True)
    with read_session(engine) as session:
        counts = load_counts(session, [a, b])
    assert (counts.wins[0, 1], counts.draws[0, 1], counts.losses[0, 1]) == (3, 1, 6)


def test_fault_counts_and_population_sides_are_stored(engine):
    run_id, (a, b) = seed_policies(engine, 2)
    with write_session(engine) as session:
        population = create_population(session, run_id, "stage2", "psro_nash")
        add_member(session, population.id, a)
        add_member(session, population.id, b)
    side_b = Side(population_id=population.id, weights=[0.25, 0.75])
    faults = {"a:net_touch": 2, "b:ball_out": 1}
    assert record_result(engine, Side(a), side_b, seed=0, wins=1, draws=0, losses=2, fault_counts=faults, key="k")
    with read_session(engine) as session:
        (row,) = session.query(MatchResult).all()
        assert row.fault_counts == faults
        assert (row.side_b_population_id, row.side_b_weights, row.episodes) == (population.id, [0.25, 0.75], 3)


@pytest.mark.parametrize(
    ("counts", "message"),
    [
        ({"wins": -1, "draws": 0, "losses": 0}, "wins must be a non-negative integer, got -1"),
        ({"wins": 1.5, "draws": 0, "losses": 0}, "got 1.5"),
        ({"wins": 1, "draws": 0, "losses": 0, "fault_counts": {"ground": -2}}, "'ground': -2"),
    ],
)
def test_bad_counts_are_refused_naming_the_value(engine, counts, message):
    _, (a, b) = seed_policies(engine, 2)
    with pytest.raises(UserError, match=message):
        record_result(engine, Side(a), Side(b), seed=0, key="k", **counts)


def test_unknown_policy_or_job_is_refused_naming_it(engine):
    _, (a,) = seed_policies(engine, 1)
    with pytest.raises(UnknownId, match="unknown policy id 404"):
        record_result(engine, Side(a), Side(404), seed=0, wins=1, draws=0, losses=0, key="k")
    with pytest.raises(UnknownId, match="unknown job id 55"):
        record_result(engine, Side(a), Side(a), seed=0, wins=1, draws=0, losses=0, job_id=55)


def test_a_side_is_exactly_one_policy_or_one_population():
    with pytest.raises(UserError, match="one policy or one population"):
        Side(policy_id=1, population_id=2)
    with pytest.raises(UserError, match="one policy or one population"):
        Side()


def _outcome(writer: int, seed: int) -> tuple[int, int, int]:
    return (writer + seed) % 3, seed % 2, (writer * seed) % 4


def _record_many(url: str, writer: int, a: int, b: int, job: int) -> int:
    """One writer process: 500 distinct results, plus a resend of 50 of its neighbour's."""
    from league.store.db import open_database

    engine = open_database(url)
    recorded = 0
    for seed in range(RESULTS_PER_WRITER):
        wins, draws, losses = _outcome(writer, seed)
        sides = (Side(a), Side(b)) if seed % 2 else (Side(b), Side(a))
        key = f"w{writer}:s{seed}"
        recorded += record_result(engine, *sides, seed=seed, wins=wins, draws=draws, losses=losses, job_id=job, key=key)
        if seed % 10 == 0:
            neighbour = (writer + 1) % WRITERS
            wins, draws, losses = _outcome(neighbour, seed)
            sides = (Side(a), Side(b)) if seed % 2 else (Side(b), Side(a))
            key = f"w{neighbour}:s{seed}"
            recorded += record_result(
                engine, *sides, seed=seed, wins=wins, draws=draws, losses=losses, job_id=job, key=key
            )
    engine.dispose()
    return recorded


@pytest.mark.slow
def test_concurrent_recording_from_8_processes_loses_nothing_and_counts_nothing_twice(engine, db_url, processes):
    _, (a, b) = seed_policies(engine, 2)
    job = _job(engine)
    recorded = processes.starmap(_record_many, [(db_url, w, a, b, job) for w in range(WRITERS)])
    assert sum(recorded) == WRITERS * RESULTS_PER_WRITER
    expected = {"a_wins": 0, "draws": 0, "a_losses": 0}
    for writer in range(WRITERS):
        for seed in range(RESULTS_PER_WRITER):
            wins, draws, losses = _outcome(writer, seed)
            a_wins, a_losses = (wins, losses) if seed % 2 else (losses, wins)
            expected["a_wins"] += a_wins
            expected["draws"] += draws
            expected["a_losses"] += a_losses
    with read_session(engine) as session:
        assert session.query(MatchResult).count() == WRITERS * RESULTS_PER_WRITER
        counts = load_counts(session, [a, b])
    assert (counts.wins[0, 1], counts.draws[0, 1], counts.losses[0, 1]) == (
        expected["a_wins"],
        expected["draws"],
        expected["a_losses"],
    )
