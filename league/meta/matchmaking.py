"""Matchmaking: whom a learner plays, and what becomes of it once trained. Pure.

Two decisions per league role (AlphaStar's roles, as TLeague's game managers split them):

- `opponent_weights`: the mixture over the candidates a learner trains against. ``meta_strategy``
  is the population's meta-strategy as solved (PSRO); the prioritised fictitious self-play
  weightings (PFSP) draw candidate B with probability proportional to f(p), p the main agent's win
  rate against B (draws as half): ``pfsp_hard`` f(p) = (1 - p)^2, the opponents it loses to most;
  ``pfsp_variance`` f(p) = p (1 - p), the opponents of its own level; ``uniform`` every candidate
  alike (fictitious self-play). An unplayed pair counts as even (p = 0.5).
- `descendant`: after training, for a main exploiter or league exploiter, whether its snapshot
  joins the league and whether it starts again from its starting weights (``reset``), or trains on
  (``continue``): it joins once it beats every opponent it must beat at ``join_win_rate`` (0.7,
  AlphaStar's), or when its step budget is spent; a main exploiter then resets, a league exploiter
  resets with probability ``league_reset_p`` (0.25).

A main agent plays ``self_play`` of its points against the newest main agent, ``pfsp`` against
every past player by PFSP, and the rest against the past main exploiters and main agents it no
longer beats (AlphaStar's 35 / 50 / 15): `main_agent_mixture` gives that mixture.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

WEIGHTINGS = ("meta_strategy", "uniform", "pfsp_hard", "pfsp_variance")
Weighting = Literal["meta_strategy", "uniform", "pfsp_hard", "pfsp_variance"]
UNPLAYED = 0.5  # an unplayed pair counts as even


def pfsp_weights(win_rates: Sequence[float | None], weighting: str = "pfsp_hard") -> list[float]:
    """PFSP's mixture over candidates given the learner's win rate against each (None: unplayed).
    Every weight 0 (the learner beats all at 1, or under ``pfsp_variance`` loses to all at 1)
    falls back to uniform: a learner always has someone to play."""
    if not win_rates:
        raise ValueError("PFSP needs at least one candidate")
    p = np.array([UNPLAYED if r is None or np.isnan(r) else float(r) for r in win_rates])
    if ((p < 0) | (p > 1)).any():
        raise ValueError(f"win rates must lie in [0, 1], got {list(win_rates)}")
    if weighting == "pfsp_hard":
        f = (1.0 - p) ** 2
    elif weighting == "pfsp_variance":
        f = p * (1.0 - p)
    elif weighting == "uniform":
        f = np.ones_like(p)
    else:
        raise ValueError(f"unknown PFSP weighting {weighting!r}; choose one of pfsp_hard, pfsp_variance, uniform")
    if f.sum() <= 0:
        f = np.ones_like(p)
    return [float(x) for x in f / f.sum()]


def opponent_weights(weighting: str, meta_strategy: Sequence[float], win_rates: Sequence[float | None]
                     ) -> list[float]:
    """The mixture a learner trains against over the population's members: the meta-strategy as
    solved, or a PFSP weighting of the main agent's win rates against them."""
    if weighting == "meta_strategy":
        if len(meta_strategy) != len(win_rates):
            raise ValueError(f"a meta-strategy of {len(meta_strategy)} for {len(win_rates)} candidates")
        return [float(w) for w in meta_strategy]
    return pfsp_weights(win_rates, weighting)


def main_agent_mixture(win_rates: Sequence[float | None], roles: Sequence[str], self_play: float = 0.35,
                       pfsp: float = 0.5, weighting: str = "pfsp_hard", forgotten_below: float = 0.7
                       ) -> list[float]:
    """A main agent's mixture over the league's players (in joining order, their roles beside):
    ``self_play`` on the newest main agent, ``pfsp`` by PFSP over every player, and the rest by
    PFSP over the main agents and main exploiters it beats less than ``forgotten_below`` (when none,
    that share goes to PFSP over every player)."""
    if len(win_rates) != len(roles) or not roles:
        raise ValueError(f"{len(win_rates)} win rates for {len(roles)} players")
    if not (self_play >= 0 and pfsp >= 0 and self_play + pfsp <= 1):
        raise ValueError(f"shares self_play {self_play} and pfsp {pfsp} must be non-negative and sum to at most 1")
    n = len(roles)
    out = np.zeros(n)
    mains = [k for k, r in enumerate(roles) if r == "main"]
    newest = mains[-1] if mains else n - 1
    out[newest] += self_play
    out += pfsp * np.array(pfsp_weights(win_rates, weighting))
    rest = 1.0 - self_play - pfsp
    forgotten = [k for k, r in enumerate(roles) if r in ("main", "main_exploiter")
                 and (UNPLAYED if win_rates[k] is None else win_rates[k]) < forgotten_below]
    if forgotten:
        out[forgotten] += rest * np.array(pfsp_weights([win_rates[k] for k in forgotten], weighting))
    else:
        out += rest * np.array(pfsp_weights(win_rates, weighting))
    return [float(x) for x in out / out.sum()]


Outcome = Literal["continue", "join", "join_and_reset"]


@dataclass(frozen=True)
class Descendant:
    outcome: Outcome
    reason: str


def descendant(role: str, win_rates: Sequence[float | None], steps: int, budget_steps: int,
               join_win_rate: float = 0.7, league_reset_p: float = 0.25, draw: float = 0.0) -> Descendant:
    """What becomes of an exploiter after a round of training: ``win_rates`` against the players it
    must beat (a main exploiter: the main agents; a league exploiter: every player), ``steps`` of
    its training so far out of ``budget_steps``; ``draw`` a uniform number in [0, 1) for the league
    exploiter's reset. A main agent always continues (its snapshots join on a schedule)."""
    if role == "main":
        return Descendant("continue", "a main agent trains on; its snapshots join the league on a schedule")
    if role not in ("main_exploiter", "league_exploiter"):
        raise ValueError(f"unknown league role {role!r}; choose one of main, main_exploiter, league_exploiter")
    rates = [UNPLAYED if r is None else float(r) for r in win_rates]
    if rates and min(rates) >= join_win_rate:
        reason = f"beats every opponent at least {join_win_rate:.2f} (lowest {min(rates):.3f})"
    elif steps >= budget_steps:
        reason = f"its step budget is spent ({steps:,} of {budget_steps:,})"
    else:
        return Descendant("continue", f"beats its opponents at {min(rates, default=0):.3f} at the lowest, "
                                      f"under {join_win_rate:.2f}, with {budget_steps - steps:,} steps left")
    resets = role == "main_exploiter" or draw < league_reset_p
    return Descendant("join_and_reset" if resets else "join", reason)
