"""Head-to-head evaluation of two sides (SPEC section 11): `hcsp eval matchup A B`.

A side is a policy id in the database, a population name (played as its latest meta-strategy,
uniform when it has none), or a flat checkpoint path. Each seed plays ``episodes`` episodes
(half with each side serving first, half in each seat; `workers.rollout.schedule`); the report
gives wins, draws and losses per side with 95% Wilson intervals of the win rate (draws as half
a win) per seed and over all seeds, and the fault reasons.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from league import registry
from league.matrix import wilson_interval
from league.models import Population, Run
from sim.errors import UserError
from workers import flat
from workers.rollout import Rollouts


@dataclass
class Contender:
    label: str
    states: list[flat.PolicyState]
    weights: list[float]


def resolve(ref: str, engine_factory: Callable[[], sa.Engine]) -> Contender:
    """A side from a checkpoint path, a policy id, or a population name (newest run first)."""
    if Path(ref).is_file():
        return Contender(f"checkpoint {ref}", [flat.load(ref)], [1.0])
    from league.db import read_session

    engine = engine_factory()
    with read_session(engine) as s:
        if ref.isdigit():
            policy = registry.get_policy(s, int(ref))
            if policy.kind != "flat" or policy.checkpoint_path is None:
                raise UserError(f"policy {ref} is a {policy.kind} policy without a flat checkpoint; "
                                f"eval matchup plays flat policies")
            return Contender(f"policy {ref} ({policy.name})", [flat.load(policy.checkpoint_path,
                                                                          policy.checkpoint_sha256)], [1.0])
        population = s.scalars(sa.select(Population).join(Run).where(Population.name == ref)
                               .order_by(Run.id.desc())).first()
        if population is None:
            raise UserError(f"{ref!r} is neither a checkpoint file, a policy id, nor a population name")
        members = [m.policy for m in population.members]
        if not members:
            raise UserError(f"population {ref!r} has no members")
        strategy = registry.latest_meta_strategy(s, population.id)
        ids = [p.id for p in members]
        weights = list(strategy.weights) if strategy and strategy.policy_ids == ids else [1 / len(ids)] * len(ids)
        states = [flat.load(p.checkpoint_path, p.checkpoint_sha256) for p in members]
        return Contender(f"population {ref} (run {population.run_id}, {len(ids)} members)", states, weights)


def side_summary(wins: int, draws: int, losses: int) -> dict[str, Any]:
    n = wins + draws + losses
    low, high = wilson_interval(np.array(wins + 0.5 * draws), np.array(n))
    return {"wins": wins, "draws": draws, "losses": losses, "win_rate": (wins + 0.5 * draws) / n if n else None,
            "ci95": [round(float(low), 4), round(float(high), 4)]}


def play_matchup(a: Contender, b: Contender, episodes: int, seeds: int, seed: int, games: int,
                 on_seed: Callable[[dict[str, Any]], None] = lambda _: None) -> dict[str, Any]:
    rollouts = Rollouts(min(games, episodes))
    per_seed, faults = [], Counter()
    total = Counter()
    for k in range(seeds):
        out = rollouts.play(a.states, a.weights, b.states, b.weights, episodes, seed + k)
        w, d, l = out["wins"], out["draws"], out["losses"]
        total.update({"w": w, "d": d, "l": l})
        faults.update(out["fault_counts"])
        row = {"seed": seed + k, "a": side_summary(w, d, l), "b": side_summary(l, d, w),
               "by_schedule": out["by_schedule"], "a_picks": out["a_picks"], "b_picks": out["b_picks"],
               "env_steps": out["env_steps"], "wall_s": round(out["wall_s"], 2)}
        per_seed.append(row)
        on_seed(row)
    rates = [r["a"]["win_rate"] for r in per_seed]
    return {
        "a": a.label, "b": b.label, "episodes_per_seed": episodes, "seeds": per_seed,
        "average": {"a_win_rate_mean": float(np.mean(rates)),
                    "a_win_rate_std": float(np.std(rates, ddof=1)) if seeds > 1 else 0.0,
                    "a": side_summary(total["w"], total["d"], total["l"]),
                    "b": side_summary(total["l"], total["d"], total["w"])},
        "fault_counts": dict(sorted(faults.items())),
    }
