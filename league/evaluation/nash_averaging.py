"""Nash averaging (docs/numbers.md; Balduzzi et al. 2018, Liu et al. 2019).

From a chosen policy set and its win-rate matrix: the payoff 2 w - 1, its maximum-entropy Nash
mixture (unique, and unchanged when a policy is cloned, so adding near-copies of a policy
cannot tilt the evaluation), each policy's rating against that mixture, and then each
population's win rate against the mixture, its members mixed by its latest meta-strategy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sqlalchemy.engine import Engine

from league.evaluation.matrix import load_counts
from league.meta.solvers import check_payoff, exploitability, maxent_nash
from league.store.db import with_retry, write_session
from league.store.models import NashEvaluation
from league.store.registry import get_population, latest_meta_strategy, member_ids
from sim.errors import UserError


@dataclass(frozen=True)
class NashAverage:
    weights: np.ndarray  # (n,): the max-entropy Nash mixture over the policy set
    ratings: np.ndarray  # (n,): each policy's payoff against the mixture; 0 on its support
    exploitability: float


def nash_average(payoff: np.ndarray) -> NashAverage:
    matrix = check_payoff(payoff)
    weights = maxent_nash(matrix)
    return NashAverage(weights, matrix @ weights, exploitability(matrix, weights))


def win_rate_against(member_win_rates: np.ndarray, member_weights: np.ndarray, mixture: np.ndarray) -> float:
    """A population's win rate against a mixture over the set: ``member_weights @ W @ mixture``
    with ``member_win_rates: (members, set)``."""
    return float(member_weights @ member_win_rates @ mixture)


def evaluate(
    engine: Engine,
    policy_ids: Sequence[int],
    population_ids: Sequence[int],
    *,
    run_id: int | None = None,
    job_id: int | None = None,
) -> NashEvaluation:
    """Nash-average ``policy_ids`` from the recorded results, score each population against the
    mixture, and store the evaluation. Every pair in the set, and every population member
    against every policy of the set, must have been played (the error lists what is missing)."""

    def attempt() -> NashEvaluation:
        with write_session(engine) as session:
            members = {pid: member_ids(session, get_population(session, pid).id) for pid in population_ids}
            everyone = list(dict.fromkeys([*policy_ids, *(m for ms in members.values() for m in ms)]))
            counts = load_counts(session, everyone)
            rates = counts.win_rates()
            index = {pid: k for k, pid in enumerate(everyone)}
            in_set = [index[pid] for pid in policy_ids]
            _require_played(rates, everyone, in_set, in_set, "the policy set")
            average = nash_average(2.0 * rates[np.ix_(in_set, in_set)] - 1.0)
            results = {}
            for population_id, ids in members.items():
                if not ids:
                    raise UserError(f"population {population_id} has no members to evaluate")
                rows = [index[pid] for pid in ids]
                _require_played(rates, everyone, rows, in_set, f"population {population_id}")
                strategy = latest_meta_strategy(session, population_id)
                if strategy is not None and strategy.policy_ids == ids:
                    weights, source = np.asarray(strategy.weights), f"meta_strategy:{strategy.iteration}"
                else:
                    weights, source = np.full(len(ids), 1.0 / len(ids)), "uniform"
                results[str(population_id)] = {
                    "win_rate": win_rate_against(rates[np.ix_(rows, in_set)], weights, average.weights),
                    "member_ids": ids,
                    "member_weights": weights.tolist(),
                    "weights_from": source,
                }
            evaluation = NashEvaluation(
                run_id=run_id,
                job_id=job_id,
                solver="maxent_nash",
                policy_ids=list(policy_ids),
                payoff=(2.0 * rates[np.ix_(in_set, in_set)] - 1.0).tolist(),
                weights=average.weights.tolist(),
                results=results,
            )
            session.add(evaluation)
            session.flush()
            return evaluation

    return with_retry(attempt)


def _require_played(
    rates: np.ndarray, ids: Sequence[int], rows: Sequence[int], columns: Sequence[int], what: str
) -> None:
    block = rates[np.ix_(rows, columns)]
    # a matchup is one unordered pair: its two seatings are merged into both cells
    pairs = {tuple(sorted((ids[rows[i]], ids[columns[j]]))) for i, j in np.argwhere(np.isnan(block))}
    missing = sorted(pairs)
    if missing:
        shown = ", ".join(f"{a} vs {b}" for a, b in missing[:10])
        raise UserError(f"{what}: {len(missing)} matchups never played ({shown})")
