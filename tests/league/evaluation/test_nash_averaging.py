"""Nash averaging over recorded results (docs/numbers.md)."""

from __future__ import annotations

import numpy as np
import pytest

from league.evaluation.nash_averaging import evaluate, nash_average, win_rate_against
from league.store.db import read_session, write_session
from league.store.models import NashEvaluation
from league.store.registry import add_member, create_population, record_meta_strategy
from league.store.results import Side, record_result
from sim.errors import UserError
from tests.league.seed import seed_policies

# Win rates of row against column for rock, paper, scissors and a weak fourth policy.
RATES = np.array(
    [
        [0.5, 0.2, 0.8, 0.9],
        [0.8, 0.5, 0.2, 0.9],
        [0.2, 0.8, 0.5, 0.9],
        [0.1, 0.1, 0.1, 0.5],
    ]
)
EPISODES = 100


def _play_all(engine, ids, rates):
    """Record every pair from both seatings, 50 episodes each, no draws."""
    for i, a in enumerate(ids):
        for j, b in enumerate(ids):
            if i < j:
                wins = round(rates[i, j] * EPISODES)
                half = EPISODES // 2
                record_result(
                    engine, Side(a), Side(b), seed=0, wins=wins // 2, draws=0, losses=half - wins // 2, key=f"{a}-{b}"
                )
                record_result(
                    engine,
                    Side(b),
                    Side(a),
                    seed=1,
                    wins=half - (wins - wins // 2),
                    draws=0,
                    losses=wins - wins // 2,
                    key=f"{b}-{a}",
                )


def test_nash_average_of_rps_with_a_clone_is_unmoved_and_rates_the_weak_policy_below_zero():
    payoff = 2 * RATES - 1
    average = nash_average(payoff)
    np.testing.assert_allclose(average.weights, [1 / 3, 1 / 3, 1 / 3, 0], atol=1e-9)
    assert average.ratings[3] < 0 and np.allclose(average.ratings[:3], 0, atol=1e-12)
    cloned = payoff[np.ix_([0, 1, 2, 2, 3], [0, 1, 2, 2, 3])]
    np.testing.assert_allclose(nash_average(cloned).weights, [1 / 3, 1 / 3, 1 / 6, 1 / 6, 0], atol=1e-9)


def test_win_rate_against_the_mixture_is_the_weighted_matrix_product():
    assert win_rate_against(RATES[[3]], np.array([1.0]), np.array([1 / 3, 1 / 3, 1 / 3, 0])) == pytest.approx(0.1)


def test_evaluate_scores_populations_against_the_recorded_nash_mixture(engine):
    run_id, ids = seed_policies(engine, 4)
    _play_all(engine, ids, RATES)
    with write_session(engine) as session:
        strong = create_population(session, run_id, "rps", "psro_nash")
        for pid in ids[:3]:
            add_member(session, strong.id, pid)
        record_meta_strategy(session, strong.id, 0, "psro_nash", [1.0, 0.0, 0.0])
        weak = create_population(session, run_id, "weak", "sp")
        add_member(session, weak.id, ids[3])
    evaluation = evaluate(engine, ids, [strong.id, weak.id], run_id=run_id)
    np.testing.assert_allclose(evaluation.weights, [1 / 3, 1 / 3, 1 / 3, 0], atol=1e-9)
    rock = evaluation.results[str(strong.id)]
    assert rock["win_rate"] == pytest.approx((0.5 + 0.2 + 0.8) / 3)
    assert rock["weights_from"] == "meta_strategy:0"
    assert evaluation.results[str(weak.id)]["win_rate"] == pytest.approx(0.1)
    with read_session(engine) as session:
        stored = session.get(NashEvaluation, evaluation.id)
        assert stored.policy_ids == ids and np.allclose(stored.payoff, -np.array(stored.payoff).T)


def test_evaluate_names_the_matchups_never_played(engine):
    run_id, ids = seed_policies(engine, 3)
    record_result(engine, Side(ids[0]), Side(ids[1]), seed=0, wins=1, draws=0, losses=0, key="k")
    with pytest.raises(UserError, match=rf"2 matchups never played \({ids[0]} vs {ids[2]}"):
        evaluate(engine, ids, [])
