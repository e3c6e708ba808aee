"""What a matchup counts of its points: the schedule of seats and first serves, how each point
ended (`fault_key`), and the rally figures (`RallyCounter`, `rally_summary`: hits and net crossings
per point, each side's share of its serves and of its receives won, the side-out rate)."""

from __future__ import annotations

import numpy as np

from sim.game import GameStep, VolleyballGame
from sim.referee import EpisodeRecord, Reason
from workers.flat import TEAM

# Points that a drone lost (docs/rules.md), for the rally statistics of a matchup
DRONE_FAULTS = frozenset({Reason.DRONE_LOW, Reason.DRONE_CROSSED_NET, Reason.WRONG_HIT, Reason.OUT_OF_TURN})


def schedule(episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: the seat of side A (0 or 1) and whether side A serves first."""
    i = np.arange(episodes)
    return i % 2, (i // 2) % 2 == 0


def fault_key(record: EpisodeRecord, a_team: int) -> str:
    """The reason as the league counts it: prefixed by the side at fault ("a:" / "b:"), or bare
    for a draw (time limit, simultaneous faults, diverged physics)."""
    if record.team is None:
        return str(record.reason)
    return f"{'a' if record.team == a_team else 'b'}:{record.reason}"


class RallyCounter:
    """Per game, what happened in the current point; totals over the points counted."""

    def __init__(self, batch: int) -> None:
        self.crossings = np.zeros(batch, dtype=np.int64)
        self.attacked = np.zeros((batch, 2), dtype=bool)  # the team's attacker sent the ball over the net
        self.totals = {"points": 0, "hits": 0, "net_crossings": 0, "drone_faults": 0, "second_attacks": 0,
                       "a_serves": 0, "a_serves_won": 0, "a_serves_lost": 0, "a_receives": 0, "a_receives_won": 0,
                       "a_receives_lost": 0, "side_outs": 0}

    def reset(self, games: np.ndarray) -> None:
        self.crossings[games] = 0
        self.attacked[games] = False

    def step(self, step: GameStep, game: VolleyballGame) -> None:
        crossed = np.flatnonzero(step.crossed)
        if crossed.size == 0:
            return
        self.crossings[crossed] += 1
        live = crossed[~step.done[crossed]]  # (the referee of a finished point is already reset)
        sender = 1 - game.referee.ball_side[live]  # the ball left this team's half
        by_attacker = game.referee.last_drone[live] == sender * TEAM + 2  # Att is the third of a team
        self.attacked[live[by_attacker], sender[by_attacker]] = True

    def count(self, game: int, record: EpisodeRecord, a_team: int, a_served: bool) -> None:
        """One point ended: side A (in seat `a_team`) served it when `a_served`. A side-out is a
        point the receiving team won."""
        t = self.totals
        played = "a_serves" if a_served else "a_receives"
        t[played] += 1
        if record.winner is not None:
            a_won = record.winner == a_team
            t[f"{played}_{'won' if a_won else 'lost'}"] += 1
            t["side_outs"] += a_won != a_served
        t["points"] += 1
        t["hits"] += sum(record.touches)
        t["net_crossings"] += int(self.crossings[game])
        t["drone_faults"] += record.reason in DRONE_FAULTS
        t["second_attacks"] += bool(self.attacked[game].all())


def rally_summary(totals: dict[str, int]) -> dict[str, float | int | None]:
    """Per-point rates of `RallyCounter.totals` (summed over seeds): hits, net crossings, drone
    faults and second attacks per point; the share of its serves and of its receives each side won
    (draws count as not won), and the side-out rate (the share of points the receiving team won)."""
    n = max(totals["points"], 1)

    def share(won: str, played: str) -> float | None:
        return totals[won] / totals[played] if totals.get(played) else None

    out = {"points": totals["points"], "hits_per_point": totals["hits"] / n,
           "net_crossings_per_point": totals["net_crossings"] / n, "drone_fault_share": totals["drone_faults"] / n,
           "second_attack_share": totals["second_attacks"] / n}
    if "a_serves" in totals:  # (counted since the serve and receive figures exist)
        out.update({"a_serve_won_share": share("a_serves_won", "a_serves"),
                    "a_receive_won_share": share("a_receives_won", "a_receives"),
                    "b_serve_won_share": share("a_receives_lost", "a_receives"),
                    "b_receive_won_share": share("a_serves_lost", "a_serves"),
                    "side_out_rate": totals["side_outs"] / n})
    return out
