"""Meta-solvers on known games, against nashpy's support enumeration, and on bad input."""

from __future__ import annotations

import warnings

import nashpy
import numpy as np
import pytest

from league.meta import solvers
from league.meta.solvers import SOLVERS, check_payoff, exploitability, game_value, maxent_nash, psro_nash, solve
from sim.errors import UserError

RPS = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])
NASH_SOLVERS = ["psro_nash", "maxent_nash"]
# Two clones of a policy tie with a third; a fourth loses to the clones but beats the third. The
# equilibria form a triangle whose entropy maximum sits on the fourth's inequality.
ACTIVE_INEQUALITY = np.array(
    [[0.0, 0.0, 0.0, 0.2], [0.0, 0.0, 0.0, 0.2], [0.0, 0.0, 0.0, -0.6], [-0.2, -0.2, 0.6, 0.0]]
)


def random_antisymmetric(n: int, rng: np.random.Generator) -> np.ndarray:
    upper = np.triu(rng.uniform(-1, 1, (n, n)), 1)
    return upper - upper.T


def transitive(n: int) -> np.ndarray:
    """Policy i beats every j < i."""
    return np.sign(np.subtract.outer(np.arange(n), np.arange(n))).astype(float)


@pytest.mark.parametrize("name", NASH_SOLVERS)
def test_rock_paper_scissors_is_uniform(name):
    np.testing.assert_allclose(SOLVERS[name](RPS), [1 / 3] * 3, atol=1e-12)


def test_rock_cloned_three_times_maxent_gives_each_clone_a_ninth():
    clones = RPS[np.ix_([0, 0, 0, 1, 2], [0, 0, 0, 1, 2])]
    np.testing.assert_allclose(maxent_nash(clones), [1 / 9, 1 / 9, 1 / 9, 1 / 3, 1 / 3], atol=1e-9)
    split = psro_nash(clones)  # any split of Rock's third is a Nash equilibrium
    assert split[:3].sum() == pytest.approx(1 / 3) and split[3:] == pytest.approx([1 / 3, 1 / 3])
    assert exploitability(clones, split) < 1e-12


def test_clone_invariance_of_maxent_on_a_random_game():
    rng = np.random.default_rng(3)
    game = random_antisymmetric(7, rng)
    base = maxent_nash(game)
    cloned_index = [0, 1, 2, 3, 4, 5, 6, 2, 2]  # policy 2 three times
    cloned = maxent_nash(game[np.ix_(cloned_index, cloned_index)])
    merged = np.bincount(cloned_index, weights=cloned)
    np.testing.assert_allclose(merged, base, atol=1e-9)
    np.testing.assert_allclose(cloned[[2, 7, 8]], base[2] / 3, atol=1e-9)


@pytest.mark.parametrize("name", NASH_SOLVERS)
def test_transitive_game_puts_everything_on_the_strongest(name):
    np.testing.assert_allclose(SOLVERS[name](transitive(6)), [0, 0, 0, 0, 0, 1], atol=1e-12)


def test_maxent_on_an_all_draw_game_is_uniform_and_on_one_policy_is_that_policy():
    np.testing.assert_allclose(maxent_nash(np.zeros((4, 4))), [0.25] * 4, atol=1e-12)
    assert maxent_nash(np.zeros((1, 1))).tolist() == [1.0]


def test_maxent_keeps_a_strategy_that_is_in_no_support_at_zero():
    # RPS plus a dominated fourth policy that loses to everything: max entropy must not take it.
    game = np.zeros((4, 4))
    game[:3, :3] = RPS
    game[:3, 3], game[3, :3] = 0.5, -0.5
    np.testing.assert_allclose(maxent_nash(game), [1 / 3, 1 / 3, 1 / 3, 0], atol=1e-12)


def test_maxent_with_an_active_inequality_matches_the_closed_form():
    game = ACTIVE_INEQUALITY
    dist = maxent_nash(game)
    assert exploitability(game, dist) < 1e-9
    # On {p4 = 0, 0.2 (p1 + p2) - 0.6 p3 >= 0} the maximum is p3 = 1/4 (boundary), p1 = p2 = 3/8.
    np.testing.assert_allclose(dist, [3 / 8, 3 / 8, 1 / 4, 0], atol=1e-7)


def test_random_games_match_nashpy_support_enumeration():
    # nashpy refuses a support whose zero weights come out of its linear solve as -1e-17, so
    # on about one game in ten it finds nothing; those games are counted, not compared.
    rng = np.random.default_rng(2024)
    compared = 0
    for n in [2, 3, 4, 5, 6] * 8:
        game = random_antisymmetric(n, rng)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            reference = [row for row, _ in nashpy.Game(game).support_enumeration()]
        assert len(reference) <= 1, "a generic antisymmetric game has one equilibrium"
        for name in NASH_SOLVERS:
            dist = SOLVERS[name](game)
            assert exploitability(game, dist) < 1e-12
            if reference:
                np.testing.assert_allclose(dist, reference[0], atol=1e-9, err_msg=name)
        compared += len(reference)
    assert compared >= 30


@pytest.mark.parametrize("n", [10, 60, 150])
def test_exploitability_is_below_1e_minus_9_on_random_games(n):
    rng = np.random.default_rng(n)
    game = random_antisymmetric(n, rng)
    for name in NASH_SOLVERS:
        dist = SOLVERS[name](game)
        assert dist.min() >= 0 and dist.sum() == pytest.approx(1.0)
        assert exploitability(game, dist) < 1e-9, name
    assert abs(game_value(game)) < 1e-9


def test_exploitability_of_non_equilibria_is_what_a_best_response_gains():
    assert exploitability(RPS, np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0)
    assert exploitability(RPS, np.array([0.5, 0.5, 0.0])) == pytest.approx(0.5)


def test_simple_solvers():
    game = transitive(4)
    assert SOLVERS["sp"](game).tolist() == [0, 0, 0, 1]
    assert SOLVERS["fsp"](game).tolist() == [0.25] * 4
    assert SOLVERS["psro_uniform"](game).tolist() == [0.25] * 4


@pytest.mark.parametrize(
    ("payoff", "message"),
    [
        ([[0.0, 1.0, 0.0]], r"square and non-empty, got shape \(1, 3\)"),
        ([[0.0, 0.5], [0.2, 0.0]], r"not antisymmetric: \[0\]\[1\] = 0.5 but \[1\]\[0\] = 0.2"),
        ([[0.0, 0.0], [0.0, 0.1]], r"diagonal \[1\]\[1\] = 0.1 must be 0"),
        ([[0.0, float("nan")], [float("nan"), 0.0]], r"non-finite cell \[0\]\[1\] = nan"),
        ([["a"]], "list of rows of numbers"),
    ],
)
def test_bad_matrices_are_refused_naming_the_cell(payoff, message):
    with pytest.raises(UserError, match=message):
        check_payoff(payoff)


def test_unknown_solver_is_named_with_the_choices():
    with pytest.raises(UserError, match="unknown solver 'nash'; choose one of sp, fsp"):
        solve("nash", RPS)


SUPPORT_GAMES = {
    "rps_cloned": RPS[np.ix_([0, 0, 0, 1, 2], [0, 0, 0, 1, 2])],
    "active_inequality": ACTIVE_INEQUALITY,
    "transitive": transitive(5),
    "all_draws": np.zeros((3, 3)),
    "random": random_antisymmetric(30, np.random.default_rng(5)),
}


@pytest.mark.parametrize("name", SUPPORT_GAMES)
def test_interior_point_and_highs_maximal_support_lps_agree_on_the_support(name):
    game = SUPPORT_GAMES[name]
    _, central_support = solvers._central_point(game)
    point, highs_support = solvers._max_support_point(game)
    assert central_support.tolist() == highs_support.tolist()
    assert exploitability(game, point) < 1e-7


def test_when_the_interior_point_solve_fails_the_highs_path_gives_the_same_equilibria(monkeypatch):
    def failed(payoff):
        return np.full(len(payoff), 1.0 / len(payoff)), np.zeros(len(payoff), dtype=bool)

    expected = {name: maxent_nash(game) for name, game in SUPPORT_GAMES.items()}
    monkeypatch.setattr(solvers, "_central_point", failed)
    for name, game in SUPPORT_GAMES.items():
        np.testing.assert_allclose(maxent_nash(game), expected[name], atol=1e-8, err_msg=name)
        assert exploitability(game, psro_nash(game)) < 1e-9
