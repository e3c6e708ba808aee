"""The win-rate matrix from counts: both seatings merged, draws as half, antisymmetric payoff."""

from __future__ import annotations

import numpy as np
import pytest

from league.evaluation.matrix import MatchCounts, check_win_rates, load_counts, wilson_interval
from league.store.db import read_session
from league.store.errors import UnknownId
from league.store.results import Side, record_result
from sim.errors import UserError
from tests.league.seed import seed_policies


def test_both_seatings_merge_into_one_cell_and_its_mirror():
    # A beat B 6-2 (2 draws) from one seat; from the other seat B beat A 3-1 (0 draws).
    counts = MatchCounts.from_results([10, 20], [(10, 20, 6, 2, 2), (20, 10, 3, 0, 1)])
    assert counts.wins.tolist() == [[0, 7], [5, 0]]
    assert counts.draws.tolist() == [[0, 2], [2, 0]]
    assert counts.losses.tolist() == [[0, 5], [7, 0]]
    rates = counts.win_rates()
    assert rates[0, 1] == pytest.approx((7 + 1) / 14)
    assert rates[0, 1] + rates[1, 0] == pytest.approx(1.0)
    payoff = counts.payoff()
    np.testing.assert_allclose(payoff, -payoff.T)


def test_the_decisive_rate_leaves_draws_out_and_is_even_when_every_episode_drew():
    counts = MatchCounts.from_results([10, 20, 30], [(10, 20, 6, 2, 2), (20, 10, 3, 0, 1), (10, 30, 0, 4, 0)])
    decisive = counts.decisive_rates()
    assert decisive[0, 1] == pytest.approx(7 / 12) and decisive[1, 0] == pytest.approx(5 / 12)
    assert decisive[0, 2] == decisive[2, 0] == 0.5  # four draws, nothing decisive
    assert np.isnan(decisive[1, 2])
    low, high = counts.decisive_intervals()
    assert low[0, 1] < decisive[0, 1] < high[0, 1] and (low[0, 2], high[0, 2]) == (0.0, 1.0)


def test_unplayed_pairs_are_nan_and_listed_and_the_diagonal_is_even():
    counts = MatchCounts.from_results([1, 2, 3], [(1, 2, 1, 0, 0)])
    rates = counts.win_rates()
    assert np.isnan(rates[0, 2]) and np.isnan(rates[2, 1])
    assert np.all(np.diag(rates) == 0.5)
    assert counts.unplayed() == [(1, 3), (2, 3)]


def test_wilson_interval_matches_the_textbook_value_and_is_vacuous_without_trials():
    low, high = wilson_interval(np.array([8.0, 0.0]), np.array([10.0, 0.0]))
    assert low[0] == pytest.approx(0.4902, abs=1e-4) and high[0] == pytest.approx(0.9433, abs=1e-4)
    assert (low[1], high[1]) == (0.0, 1.0)


def test_counts_from_the_database_match_the_recorded_results(engine):
    _, (a, b, c) = seed_policies(engine, 3)
    record_result(engine, Side(a), Side(b), seed=0, wins=4, draws=1, losses=0, key="1")
    record_result(engine, Side(b), Side(a), seed=1, wins=2, draws=0, losses=3, key="2")
    record_result(engine, Side(c), Side(a), seed=2, wins=5, draws=0, losses=0, key="3")
    with read_session(engine) as session:
        counts = load_counts(session, [a, b])
    assert counts.policy_ids == (a, b)
    assert (counts.wins[0, 1], counts.draws[0, 1], counts.losses[0, 1]) == (7, 1, 2)
    assert counts.win_rates()[0, 1] == pytest.approx(7.5 / 10)


def test_unknown_policy_in_a_matrix_request_is_named(engine):
    _, (a,) = seed_policies(engine, 1)
    with read_session(engine) as session, pytest.raises(UnknownId, match="unknown policy id 123"):
        load_counts(session, [a, 123])


@pytest.mark.parametrize(
    ("rates", "message"), [([[0.5, 1.2], [-0.2, 0.5]], r"\[0\]\[1\] = 1.2"), ([[float("nan")]], "nan")]
)
def test_win_rates_outside_0_1_are_named(rates, message):
    with pytest.raises(UserError, match=message):
        check_win_rates(rates)
