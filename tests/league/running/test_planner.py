"""The planner decides every stage from a snapshot of the database alone (no Ray, no database)."""

import pytest

from league.evaluation.matrix import MatchCounts
from league.running.config import LeagueConfig
from league.running.planner import Snapshot, plan


def config(kind="flat", size=3, episodes=4, seeds=2, budget=1000, nash=True):
    return LeagueConfig.model_validate({
        "run": {"name": "p", "seed": 7}, "population": {"kind": kind, "size": size},
        "evaluation": {"episodes": episodes, "seeds": seeds, "budget_episodes": budget, "nash_average": nash}})


def snap(members=(), results=(), spent=0, strategy=None, failed=(), nash=False):
    return Snapshot(failed=list(failed), members=list(members),
                    counts=MatchCounts.from_results(list(members), list(results)), spent_episodes=spent,
                    strategy_ids=strategy, nash_done=nash, population_id=5)


@pytest.mark.parametrize("kind, first", [("flat", "train_flat"), ("high_level", "seed_random")])
def test_an_empty_population_starts_by_kind(kind, first):
    decision = plan(config(kind), snap())
    assert [j.kind for j in decision.jobs] == [first] and decision.jobs[0].payload == {"generation": 0}


def test_a_new_member_is_solved_then_a_best_response_is_trained_against_it():
    c = config("high_level")
    solved = plan(c, snap(members=[11]))
    assert solved.stage == "solved" and solved.strategy == [1.0] and not solved.jobs
    train = plan(c, snap(members=[11], strategy=[11]))
    assert [(j.kind, j.payload) for j in train.jobs] == [("train_high_level", {"generation": 1})]


def test_short_cells_get_matchups_least_played_first_each_missing_seed():
    results = [(1, 2, 2, 0, 2)]  # cell (1, 2) has 4 of its 8 episodes; (1, 3) and (2, 3) none
    decision = plan(config(), snap(members=[1, 2, 3], results=results, spent=4))
    assert decision.stage == "evaluate"
    cells = [(j.payload["a"], j.payload["b"], j.payload["seed"]) for j in decision.jobs]
    assert cells == [(1, 3, 7), (1, 3, 8), (2, 3, 7), (2, 3, 8), (1, 2, 8)]
    assert [j.priority for j in decision.jobs] == [0, 0, 0, 0, -4]


def test_a_spent_budget_fails_the_run_naming_it():
    decision = plan(config(budget=1000), snap(members=[1, 2], spent=1000))
    assert decision.status == "failed" and "evaluation.budget_episodes 1000 is spent" in decision.error


def test_a_failed_job_stops_the_run_naming_it():
    decision = plan(config(), snap(members=[1], failed=[(9, "train_high_level", "boom")]))
    assert decision.stage == "failed" and decision.error == "job 9 (train_high_level) failed for good: boom"


def test_a_full_population_is_nash_averaged_once_then_done():
    full = [(1, 2, 8, 0, 0)]
    c = config(size=2, seeds=2)
    solved = plan(c, snap(members=[1, 2], results=full, spent=8))
    assert solved.stage == "solved" and solved.strategy == pytest.approx([1.0, 0.0])
    nash = plan(c, snap(members=[1, 2], results=full, spent=8, strategy=[1, 2]))
    assert [(j.kind, j.payload) for j in nash.jobs] == [("nash_average", {"population_id": 5})]
    assert plan(c, snap(members=[1, 2], results=full, spent=8, strategy=[1, 2], nash=True)).status == "done"
