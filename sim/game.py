"""`VolleyballGame`: B games of 3v3 drone volleyball, stepped together (docs/rules.md).

Each step takes PRT actions for six drones (B, 6, 4), steps the physics, lets the referee judge
every substep, resets the games whose point ended (keeping their records), and returns both
teams' views for the observation builders.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from sim.batch import BatchSim
from sim.frames import TEAM_SIGN, euler_to_quat
from sim.observations import TeamView, build_view, high_level_obs
from sim.referee import REASON_CODE, EpisodeRecord, Reason, Referee, RefereeStep
from sim.spec import WorldSpec

# Start positions in the team's frame (docs/rules.md): (low, high) corners of uniform boxes.
SERVER_START = ((6.0, 0.0, 1.8), (6.0, 0.0, 2.0))
RECEIVER_START = ((4.0, 0.0, 1.0), (4.0, 0.0, 1.0))
SECPASS_START = ((1.9, -2.1, 1.7), (2.1, -1.9, 1.9))
ATT_START = ((1.8, 1.3, 2.3), (2.2, 1.7, 2.7))
BALL_START = ((6.0, -0.1, 4.8), (6.0, 0.1, 5.0))
ANGLE_NOISE = 0.1  # rad, roll/pitch/yaw
VELOCITY_NOISE = 0.1  # m/s and rad/s


@dataclass(frozen=True)
class GameOptions:
    """Options off by default: the paper's sim2real choices."""

    obs_latency: int = 0  # control steps by which the views lag the world
    restitution_range: tuple[float, float] | None = None  # per-world ball-racket restitution
    start_noise_scale: float = 1.0  # scales the start noise of docs/rules.md (0 for exact starts)
    action_mode: str = "prt"


@dataclass
class GameStep:
    view: TeamView  # both teams' views after the step (of the new point where a game was reset)
    hits: np.ndarray  # (B, 6) int: racket hits per drone in this step
    crossed: np.ndarray  # (B,) bool: the ball crossed the net
    reset: np.ndarray  # (B,) bool: the point ended and a new one began
    done: np.ndarray  # (B,) bool: the point ended in this step (same as reset with auto-reset)
    judged: RefereeStep  # the referee's arrays for this step
    records: list[EpisodeRecord] = field(default_factory=list)  # finished points, batch order
    diverged: np.ndarray | None = None  # (B,) bool: the physics blew up; the game was reset as a draw
    final_qpos: np.ndarray | None = None  # (B, nq): qpos at the end of the step, before any auto-reset
    on_racket: np.ndarray | None = None  # (B,) bool: the ball touches a racket at the step's last substep

    @property
    def events(self) -> np.ndarray:
        """(B,) bool: the high level acts at resets, racket hits and net crossings."""
        return self.reset | self.crossed | (self.hits > 0).any(axis=1)


class VolleyballGame:
    def __init__(self, batch: int, seed: int = 0, spec: WorldSpec | None = None, nthread: int | None = None,
                 options: GameOptions | None = None, auto_reset: bool = True) -> None:
        self.options = options or GameOptions()
        self.sim = BatchSim(batch, spec, nthread=nthread, action_mode=self.options.action_mode)
        self.spec = self.sim.spec
        self.batch = batch
        self.n = self.spec.n_drones
        self.auto_reset = auto_reset
        self.rng = np.random.default_rng(seed)
        self.referee = Referee(batch, self.sim.layout, self.spec, qpos_start=self.sim.offsets["qpos"].start)
        if self.options.restitution_range is not None:
            lo, hi = self.options.restitution_range
            self.sim.vary(restitution=self.rng.uniform(lo, hi, size=batch))
        self._views: deque[TeamView] = deque(maxlen=self.options.obs_latency + 1)
        self.serving = np.zeros(batch, dtype=np.int64)

    # ------------------------------------------------------------------------------ resets
    def reset(self, seed: int | None = None) -> TeamView:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.reset_games(np.arange(self.batch))
        self._views.clear()
        return self._observe()

    def reset_games(self, games: np.ndarray, serving: np.ndarray | None = None) -> None:
        """New points in the given games: serving team drawn at random unless given."""
        games = np.asarray(games, dtype=np.int64)
        if games.size == 0:
            return
        if serving is None:
            serving = self.rng.integers(0, 2, size=games.size)
        rows = self.start_states(serving)
        self.sim.set_states(games, rows)
        self.serving[games] = serving
        self.referee.start(games, serving, ball_x=self.sim.qpos(rows)[:, 7 * self.n])

    def start_states(self, serving: np.ndarray) -> np.ndarray:
        """Full-physics states (N, nstate) of new points, docs/rules.md, one per serving team."""
        count, n, half = serving.size, self.n, self.n // 2
        rng, noise = self.rng, self.options.start_noise_scale
        qpos = np.zeros((count, self.sim.model.nq))
        qvel = np.zeros((count, self.sim.model.nv))
        for team in (0, 1):
            serves = serving == team
            boxes = [np.where(serves[:, None], np.array(SERVER_START[k]), np.array(RECEIVER_START[k]))
                     for k in (0, 1)]
            first = _uniform(rng, boxes[0], boxes[1], count)
            second = _uniform(rng, *SECPASS_START, count)
            third = _uniform(rng, *ATT_START, count)
            for slot, pos in enumerate((first, second, third)):
                i = team * half + slot
                pos = pos * TEAM_SIGN[team]
                angles = noise * rng.uniform(-ANGLE_NOISE, ANGLE_NOISE, size=(count, 3))
                angles[:, 2] += np.pi * team  # team 1 faces its own +x, as team 0 does
                qpos[:, 7 * i : 7 * i + 3] = pos
                qpos[:, 7 * i + 3 : 7 * i + 7] = euler_to_quat(angles[:, 0], angles[:, 1], angles[:, 2])
                qvel[:, 6 * i : 6 * i + 6] = noise * rng.uniform(-VELOCITY_NOISE, VELOCITY_NOISE, size=(count, 6))
        ball = _uniform(rng, *BALL_START, count)
        ball = ball * np.where(serving[:, None] == 1, TEAM_SIGN[1], TEAM_SIGN[0])
        qpos[:, 7 * n : 7 * n + 3] = ball
        qpos[:, 7 * n + 3] = 1.0
        hover = (self.spec.drone.hover_action + 1.0) / 2.0
        act = np.full((count, self.sim.model.nu), hover)
        return self.sim.make_states(qpos, qvel, act)

    # -------------------------------------------------------------------------------- step
    def step(self, actions: np.ndarray) -> GameStep:
        out = self.sim.step(actions)
        judged = self.referee.step(out.states, out.sensors)
        done = judged.done | out.diverged
        if out.diverged.any():  # a blown-up world ends its point as a draw
            judged.done |= out.diverged
            judged.winner[out.diverged] = -1
            judged.fault_team[out.diverged] = -1
            judged.fault_drone[out.diverged] = -1
            judged.reason[out.diverged] = REASON_CODE[Reason.PHYSICS_DIVERGED]
        records = judged.records()
        final_qpos = self.sim.qpos(out.states[:, -1]).copy()
        on_racket = (out.sensors[:, -1, self.sim.layout.ball_racket] > 0).any(axis=1)
        if self.auto_reset and done.any():
            self.reset_games(np.flatnonzero(done))
        return GameStep(view=self._observe(), hits=judged.hits, crossed=judged.crossed, reset=done & self.auto_reset,
                        done=done, judged=judged, records=records, diverged=out.diverged, final_qpos=final_qpos,
                        on_racket=on_racket & ~done)

    def _observe(self) -> TeamView:
        ref = self.referee
        view = build_view(self.sim.qpos(), self.sim.qvel(), self.sim.act(), ref.turn, ref.touched,
                          ref.ball_side, ref.in_serve, self.n)
        self._views.append(view)
        return self._views[0]

    def high_level_obs(self, view: TeamView | None = None) -> np.ndarray:
        return high_level_obs(view or self._views[-1])

    def close(self) -> None:
        self.sim.close()


def _uniform(rng: np.random.Generator, low, high, count: int) -> np.ndarray:
    """(count, 3) points uniform in the boxes [low, high] (each (3,) or (count, 3))."""
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    return low + (high - low) * rng.random((count, 3))
