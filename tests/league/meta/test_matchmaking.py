"""Matchmaking: PFSP's weightings, a main agent's mixture, an exploiter's descendant, and the
league's training mixture (`[matchmaking] opponents`) read from a real database's results."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from league.meta.matchmaking import descendant, main_agent_mixture, opponent_weights, pfsp_weights
from league.running.config import LeagueConfig
from league.running.training_jobs import training_weights
from league.store.db import read_session, write_session
from league.store.registry import record_meta_strategy
from league.store.results import Side, record_result
from tests.league.seed import seed_policies


def test_pfsp_hard_plays_most_whom_the_learner_loses_to():
    weights = pfsp_weights([0.9, 0.5, 0.1], "pfsp_hard")
    assert weights == pytest.approx([0.01 / 1.07, 0.25 / 1.07, 0.81 / 1.07])


def test_pfsp_variance_plays_most_those_of_its_own_level():
    weights = pfsp_weights([1.0, 0.5, 0.2], "pfsp_variance")
    assert weights[0] == 0 and weights[1] > weights[2] > 0 and sum(weights) == pytest.approx(1)


def test_unplayed_counts_as_even_and_nothing_left_falls_back_to_uniform():
    assert pfsp_weights([None, 0.5], "pfsp_hard") == pytest.approx([0.5, 0.5])
    assert pfsp_weights([1.0, 1.0], "pfsp_hard") == [0.5, 0.5]  # it beats everyone: still plays someone
    assert pfsp_weights([0.3, 0.9], "uniform") == [0.5, 0.5]


@pytest.mark.parametrize(("rates", "weighting", "message"), [
    ([], "pfsp_hard", "at least one"), ([1.5], "pfsp_hard", r"\[0, 1\]"), ([0.5], "pfsp_cubic", "unknown")])
def test_bad_pfsp_inputs_are_refused(rates, weighting, message):
    with pytest.raises(ValueError, match=message):
        pfsp_weights(rates, weighting)


def test_the_meta_strategy_is_taken_as_solved():
    assert opponent_weights("meta_strategy", [0.2, 0.8], [0.1, 0.9]) == [0.2, 0.8]
    assert opponent_weights("pfsp_hard", [0.2, 0.8], [0.0, 1.0]) == [1.0, 0.0]


def test_a_main_agent_plays_self_play_pfsp_and_the_forgotten():
    roles = ["main", "main_exploiter", "main", "league_exploiter"]
    rates = [0.95, 0.4, 0.5, 0.8]  # it no longer beats the main exploiter (0.4) nor itself (0.5)
    mix = main_agent_mixture(rates, roles)
    hard = pfsp_weights(rates)
    forgotten = pfsp_weights([0.4, 0.5])
    expected = [0.5 * hard[0], 0.5 * hard[1] + 0.15 * forgotten[0], 0.35 + 0.5 * hard[2] + 0.15 * forgotten[1],
                0.5 * hard[3]]
    assert mix == pytest.approx(expected) and sum(mix) == pytest.approx(1)


def test_an_exploiter_joins_when_it_beats_every_opponent_or_its_budget_is_spent():
    assert descendant("main_exploiter", [0.8, 0.65], 100, 1000).outcome == "continue"
    assert descendant("main_exploiter", [0.8, 0.75], 100, 1000).outcome == "join_and_reset"
    assert descendant("main_exploiter", [0.1], 1000, 1000).outcome == "join_and_reset"
    assert descendant("league_exploiter", [0.9], 100, 1000, draw=0.1).outcome == "join_and_reset"
    assert descendant("league_exploiter", [0.9], 100, 1000, draw=0.5).outcome == "join"
    assert descendant("main", [1.0], 10**9, 1).outcome == "continue"
    with pytest.raises(ValueError, match="unknown league role"):
        descendant("exploiter", [0.9], 1, 1)


@pytest.mark.parametrize("weighting", ["meta_strategy", "pfsp_hard", "pfsp_variance"])
def test_the_league_trains_against_the_mixture_its_config_names(engine, weighting):
    run_id, ids = seed_policies(engine, 3)
    with write_session(engine) as s:
        record_meta_strategy(s, _population(s, run_id, ids), 2, "psro_nash", [0.6, 0.3, 0.1])
    # the newest member (ids[2]) beats ids[0] 9 of 10 and loses to ids[1] 8 of 10
    record_result(engine, Side(policy_id=ids[2]), Side(policy_id=ids[0]), seed=0, wins=9, draws=0, losses=1, key="a")
    record_result(engine, Side(policy_id=ids[1]), Side(policy_id=ids[2]), seed=0, wins=8, draws=0, losses=2, key="b")
    config = LeagueConfig.model_validate({"run": {"name": "m"}, "matchmaking": {"opponents": weighting}})
    with read_session(engine) as s:
        from league.store import registry

        population = registry.latest_run(s).populations[0]
        weights = training_weights(SimpleNamespace(config=config), s, ids,
                                   registry.latest_meta_strategy(s, population.id))
    expected = {"meta_strategy": [0.6, 0.3, 0.1], "pfsp_hard": pfsp_weights([0.9, 0.2, 0.5], "pfsp_hard"),
                "pfsp_variance": pfsp_weights([0.9, 0.2, 0.5], "pfsp_variance")}[weighting]
    assert weights == pytest.approx(expected)


def _population(s, run_id: int, ids: list[int]) -> int:
    from league.store.registry import add_member, create_population

    population = create_population(s, run_id, "main", "psro_nash")
    for pid in ids:
        add_member(s, population.id, pid)
    return population.id
