"""The win-rate matrix, derived from recorded match counts (never stored as the truth).

Every matchup is played from both seatings; a result (A vs B: wins, draws, losses) counts for
cell [A, B] as it is and for cell [B, A] mirrored, so ``wins[i, j] == losses[j, i]`` and the
win rates satisfy ``w[i, j] + w[j, i] == 1``: the payoff ``2 w - 1`` is antisymmetric by
construction. A draw counts as half a win; the decisive rate W / (W + L), the paper's convention
(`league.evaluation.outcomes`), stands beside it. A policy against itself is 0.5 by symmetry.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from league.store.errors import UnknownId
from league.store.models import MatchResult, Policy
from sim.errors import UserError

Z_95 = 1.959963984540054


@dataclass(frozen=True)
class MatchCounts:
    """Counts over a policy set, both seatings merged, from the row policy's point of view."""

    policy_ids: tuple[int, ...]
    wins: np.ndarray  # (n, n) int
    draws: np.ndarray  # (n, n) int
    losses: np.ndarray  # (n, n) int

    @classmethod
    def from_results(
        cls, policy_ids: Sequence[int], results: Sequence[tuple[int, int, int, int, int]]
    ) -> MatchCounts:
        """``results``: (side A policy, side B policy, wins, draws, losses) as A saw them;
        results involving a policy outside ``policy_ids`` are ignored."""
        index = {pid: k for k, pid in enumerate(policy_ids)}
        n = len(policy_ids)
        wins, draws, losses = (np.zeros((n, n), dtype=np.int64) for _ in range(3))
        for a, b, w, d, l in results:
            if a not in index or b not in index:
                continue
            i, j = index[a], index[b]
            wins[i, j] += w
            losses[i, j] += l
            draws[i, j] += d
            wins[j, i] += l
            losses[j, i] += w
            draws[j, i] += d
        return cls(tuple(policy_ids), wins, draws, losses)

    def plus(self, other: MatchCounts) -> MatchCounts:
        """These counts and ``other``'s, over the same policies (e.g. the results recorded since)."""
        if other.policy_ids != self.policy_ids:
            raise ValueError("counts over different policies do not add")
        return MatchCounts(self.policy_ids, self.wins + other.wins, self.draws + other.draws,
                           self.losses + other.losses)

    @property
    def episodes(self) -> np.ndarray:
        return self.wins + self.draws + self.losses

    def win_rates(self) -> np.ndarray:
        """``(n, n)``: (wins + draws / 2) / episodes; NaN where a pair was never played."""
        episodes = self.episodes
        with np.errstate(invalid="ignore", divide="ignore"):
            rates = (self.wins + 0.5 * self.draws) / episodes
        rates[episodes == 0] = np.nan
        np.fill_diagonal(rates, 0.5)
        return rates

    def decisive_rates(self) -> np.ndarray:
        """``(n, n)``: wins / (wins + losses), 0.5 where every episode was a draw; NaN where a pair
        was never played."""
        decisive = self.wins + self.losses
        with np.errstate(invalid="ignore", divide="ignore"):
            rates = np.where(decisive > 0, self.wins / decisive, 0.5)
        rates[self.episodes == 0] = np.nan
        np.fill_diagonal(rates, 0.5)
        return rates

    def decisive_intervals(self, z: float = Z_95) -> tuple[np.ndarray, np.ndarray]:
        """Wilson score interval per cell of the decisive rate: ``(low, high)``, each (n, n)."""
        return wilson_interval(self.wins, self.wins + self.losses, z)

    def payoff(self) -> np.ndarray:
        return payoff_from_win_rates(self.win_rates())

    def intervals(self, z: float = Z_95) -> tuple[np.ndarray, np.ndarray]:
        """Wilson score interval per cell (draws as half a win): ``(low, high)``, each (n, n)."""
        return wilson_interval(self.wins + 0.5 * self.draws, self.episodes, z)

    def unplayed(self) -> list[tuple[int, int]]:
        """Policy-id pairs (i < j) with no recorded episode."""
        n = len(self.policy_ids)
        episodes = self.episodes
        return [
            (self.policy_ids[i], self.policy_ids[j])
            for i in range(n)
            for j in range(i + 1, n)
            if episodes[i, j] == 0
        ]


def payoff_from_win_rates(win_rates: np.ndarray) -> np.ndarray:
    return 2.0 * np.asarray(win_rates, dtype=float) - 1.0


def check_win_rates(win_rates: object) -> np.ndarray:
    """A win-rate matrix as floats, or a ``UserError`` naming the first cell outside [0, 1]."""
    try:
        rates = np.asarray(win_rates, dtype=float)
    except (TypeError, ValueError) as exc:
        raise UserError(f"win-rate matrix must be a list of rows of numbers: {exc}") from exc
    outside = np.argwhere(~((rates >= 0) & (rates <= 1))) if rates.ndim == 2 else []
    if len(outside):
        i, j = outside[0]
        raise UserError(f"win rate [{i}][{j}] = {rates[i, j]} is not a number in [0, 1]")
    return rates


def wilson_interval(
    successes: np.ndarray, trials: np.ndarray, z: float = Z_95
) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval for a binomial proportion; (0, 1) where there are no trials."""
    successes, trials = np.asarray(successes, dtype=float), np.asarray(trials, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = successes / trials
        denom = 1 + z**2 / trials
        centre = (p + z**2 / (2 * trials)) / denom
        half = z * np.sqrt(p * (1 - p) / trials + z**2 / (4 * trials**2)) / denom
    empty = trials == 0
    return np.where(empty, 0.0, centre - half), np.where(empty, 1.0, centre + half)


def load_counts(session: Session, policy_ids: Sequence[int], after_id: int = 0,
                upto_id: int | None = None) -> MatchCounts:
    """Counts among ``policy_ids`` from every policy-vs-policy result recorded (only those with
    ``after_id < id <= upto_id``, when given: what was recorded since counts were read); an
    unknown id is an ``UnknownId`` error naming it."""
    ids = list(dict.fromkeys(policy_ids))
    if len(ids) != len(policy_ids):
        raise UserError(f"policy ids repeat in {list(policy_ids)}")
    found = set(session.scalars(sa.select(Policy.id).where(Policy.id.in_(ids))))
    if missing := set(ids) - found:
        raise UnknownId("policy", missing)
    rows = session.execute(
        sa.select(
            MatchResult.side_a_policy_id,
            MatchResult.side_b_policy_id,
            sa.func.sum(MatchResult.wins),
            sa.func.sum(MatchResult.draws),
            sa.func.sum(MatchResult.losses),
        )
        .where(MatchResult.side_a_policy_id.in_(ids), MatchResult.side_b_policy_id.in_(ids),
               MatchResult.id > after_id, *([] if upto_id is None else [MatchResult.id <= upto_id]))
        .group_by(MatchResult.side_a_policy_id, MatchResult.side_b_policy_id)
    ).all()
    return MatchCounts.from_results(ids, [tuple(int(v) for v in row) for row in rows])
