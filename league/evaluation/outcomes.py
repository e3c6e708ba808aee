"""How a matchup is scored and how its points ended: one place for both win-rate conventions.

- **draws as half** (the league's, and the Nash meta-solver's): (W + D/2) / (W + D + L);
- **decisive** (the paper's): W / (W + L), 0.5 when no point was decisive.

Each comes with its 95% Wilson interval. How points ended is read from a result's fault counts
(`workers.rallies.fault_key`: "a:<reason>" / "b:<reason>" for the side at fault, a bare reason
for a draw) and grouped by `sim.referee.Reason`, in the order tables show them.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np

from league.evaluation.matrix import wilson_interval
from sim.referee import REASONS, Reason

POINT_END_NAMES = {
    Reason.TIME_LIMIT: "time limit",
    Reason.BALL_LANDED: "landed in court",
    Reason.BALL_OUT: "out",
    Reason.BALL_IN_NET: "net",
    Reason.DRONE_LOW: "drone low",
    Reason.DRONE_CROSSED_NET: "drone crossed the net",
    Reason.OUT_OF_TURN: "touch out of turn",
    Reason.WRONG_HIT: "hit off the racket",
    Reason.SIMULTANEOUS_FAULTS: "both faulted",
    Reason.PHYSICS_DIVERGED: "physics diverged",
}
ORDER = (Reason.TIME_LIMIT, Reason.BALL_LANDED, Reason.BALL_OUT, Reason.BALL_IN_NET,
         *(r for r in REASONS if r not in (Reason.TIME_LIMIT, Reason.BALL_LANDED, Reason.BALL_OUT, Reason.BALL_IN_NET)))


def draws_as_half(wins: int, draws: int, losses: int) -> float | None:
    """(W + D/2) / (W + D + L); None when nothing was played."""
    n = wins + draws + losses
    return (wins + 0.5 * draws) / n if n else None


def decisive_rate(wins: int, losses: int) -> float:
    """W / (W + L); 0.5 when no point was decisive."""
    return wins / (wins + losses) if wins + losses else 0.5


def _interval(successes: float, trials: int) -> list[float]:
    low, high = wilson_interval(np.array(successes), np.array(trials))
    return [round(float(low), 4), round(float(high), 4)]


def side_summary(wins: int, draws: int, losses: int) -> dict[str, Any]:
    """W/D/L of one side, with both conventions and their 95% Wilson intervals."""
    n = wins + draws + losses
    return {"wins": wins, "draws": draws, "losses": losses,
            "win_rate": draws_as_half(wins, draws, losses), "ci95": _interval(wins + 0.5 * draws, n),
            "decisive_rate": decisive_rate(wins, losses), "decisive_ci95": _interval(wins, wins + losses)}


def over_seeds(rows: list[Mapping[str, Any]]) -> dict[str, Any]:
    """A matchup's seeds (each with wins, draws, losses and fault counts) merged: W/D/L with both
    rates and their intervals, each rate's mean and spread over seeds, and how the points ended."""
    w, d, l = (sum(int(r[k]) for r in rows) for k in ("wins", "draws", "losses"))
    out: dict[str, Any] = {"episodes": w + d + l, **side_summary(w, d, l)}
    for key, rates in (("win_rate", [draws_as_half(r["wins"], r["draws"], r["losses"]) for r in rows]),
                       ("decisive_rate", [decisive_rate(r["wins"], r["losses"]) for r in rows])):
        out[f"{key}_mean"] = float(np.mean(rates)) if rates else None
        out[f"{key}_std"] = float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0
    out["point_ends"] = point_ends(sum((Counter(r.get("fault_counts", {})) for r in rows), Counter()))
    return out


def flip(fault_counts: Mapping[str, int]) -> dict[str, int]:
    """The same fault counts seen from side B: "a:" and "b:" swapped."""
    swap = {"a": "b", "b": "a"}
    out: dict[str, int] = {}
    for key, n in fault_counts.items():
        side, sep, reason = key.partition(":")
        out[f"{swap[side]}:{reason}" if sep else key] = int(n)
    return out


def point_ends(fault_counts: Mapping[str, int]) -> dict[str, dict[str, int]]:
    """{reason: {"a": points side A lost so, "b": side B's, "draw": drawn so}}, reasons that
    occurred only, in table order; a key that is no reason is refused by name."""
    ends: dict[Reason, dict[str, int]] = {}
    for key, n in fault_counts.items():
        side, sep, reason = key.partition(":")
        if not sep:
            side, reason = "draw", key
        if side not in ("a", "b", "draw") or reason not in REASONS:
            raise ValueError(f"fault count {key!r} is not '<a|b>:<reason>' or a draw's reason; reasons: "
                             f"{[r.value for r in REASONS]}")
        entry = ends.setdefault(Reason(reason), {})
        entry[side] = entry.get(side, 0) + int(n)
    return {r.value: ends[r] for r in ORDER if r in ends}


def point_ends_text(ends: Mapping[str, Mapping[str, int]], a: str = "a", b: str = "b") -> str:
    """One line: "time limit 12; landed in court: a 49, b 301; ..." with the sides named a and b."""
    parts = []
    for reason, counts in ends.items():
        name = POINT_END_NAMES[Reason(reason)]
        if set(counts) == {"draw"}:
            parts.append(f"{name} {counts['draw']}")
        else:
            sides = [f"{label} {counts[k]}" for k, label in (("a", a), ("b", b), ("draw", "draw")) if counts.get(k)]
            parts.append(f"{name}: {', '.join(sides)}")
    return "; ".join(parts) or "no points"


def serve_receive_text(rally: Mapping[str, Any], a: str = "A", b: str = "B") -> str:
    """The serve and receive figures of a matchup's rally summary, in words ('' before they existed)."""
    if rally.get("side_out_rate") is None:
        return ""

    def pct(x: float | None) -> str:
        return "-" if x is None else f"{100 * x:.1f}%"

    return (f"{a} won {pct(rally['a_serve_won_share'])} of its serves and {pct(rally['a_receive_won_share'])} of its "
            f"receives, {b} {pct(rally['b_serve_won_share'])} and {pct(rally['b_receive_won_share'])}; "
            f"side-out rate {pct(rally['side_out_rate'])} (points the receiving team won)")
