"""Ball banks: recorded ball states shipped beside the skills, and the ball's part of recorded
full-physics states (`sim.tasks.base.record_hit_bank` records those at a frozen skill's hit)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.batch import BatchSim
from sim.errors import UserError
from sim.spec import WorldSpec


def ball_rows(rows: np.ndarray, source_teams: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The ball's qpos (N, 7) and qvel (N, 6) in full-physics states of a world with `source_teams`."""
    one = BatchSim(1, WorldSpec(teams=source_teams), nthread=1)
    k = len(source_teams)
    q, v = one.qpos(rows)[:, 7 * k : 7 * k + 7].copy(), one.qvel(rows)[:, 6 * k : 6 * k + 6].copy()
    one.close()
    return q, v


def load_ball_bank(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A recorded bank of ball states: qpos (N, 7) and qvel (N, 6)."""
    try:
        with np.load(path) as data:
            q, v = data["q"], data["v"]
    except (OSError, KeyError, ValueError) as exc:
        raise UserError(f"{path}: not a ball bank with arrays q (N, 7) and v (N, 6): {exc}") from None
    if q.ndim != 2 or q.shape[1] != 7 or v.shape != (q.shape[0], 6) or not len(q):
        raise UserError(f"{path}: a ball bank needs q (N, 7) and v (N, 6); got {q.shape} and {v.shape}")
    return q, v
