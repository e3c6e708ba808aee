"""State banks: full-physics states recorded at a frozen skill's hit, the starts of the skills
chained after it (policy chaining), and recorded ball banks shipped beside the skills."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sim.batch import BatchSim
from sim.errors import UserError
from sim.spec import WorldSpec

if TYPE_CHECKING:
    from sim.tasks.base import Policy, SkillTask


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


def record_hit_bank(task_cls: type[SkillTask], policy: Policy, size: int, seed: int = 0,
                    batch: int = 256, max_episodes: int = 20, clear_of_racket: bool = False,
                    partners: Mapping[str, Policy] | None = None, with_context: bool = False):
    """Full-physics states (size, nstate) at the moment `policy` (frozen, deterministic) hits the
    ball in `task_cls`'s episodes: the starts of the hover (or next skill) trained after it.
    With `with_context`, also each state's `task.context` row: (states, context).

    With `clear_of_racket` a state is taken at the first step after the hit in which the ball no
    longer touches the racket (for a skill played against the ball in flight: otherwise the
    ongoing contact would count as a second touch)."""
    task = task_cls(batch, seed=seed, nthread=None, partners=partners, bank_size=size)  # its own bank, if chained
    rows: list[np.ndarray] = []
    contexts: list[np.ndarray] = []
    obs = task.reset()
    steps = 0
    waiting = np.zeros(batch, dtype=bool)  # hit, still on the racket
    racket = task.sim.layout.ball_racket.start + task.trained
    limit = max_episodes * task.max_steps  # each world gets this many episodes to hit
    while sum(len(r) for r in rows) < size and steps < limit:
        before = task.hit.copy()
        out = task.step(policy(obs))
        obs = out.obs
        steps += 1
        hit_now = task.hit & ~before & ~out.done
        if clear_of_racket:
            waiting = (waiting | hit_now) & ~out.done
            clear = waiting & (task.sim.last_sensors[:, :, racket] == 0).all(axis=1)
            waiting &= ~clear
            new = np.flatnonzero(clear & ~hit_now)
        else:
            new = np.flatnonzero(hit_now)
        if new.size:
            rows.append(task.sim.state[new].copy())
            contexts.append(task.context(new))
    task.close()
    if not rows:
        raise UserError(f"the frozen {task_cls.name} policy never hit the ball in {steps} steps: cannot chain")
    states = np.concatenate(rows)[:size]
    return (states, np.concatenate(contexts)[:size]) if with_context else states
