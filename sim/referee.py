"""The referee: the rules of docs/rules.md, decided per physics substep for a whole batch.

It reads the full states and the contact sensors of every substep, shaped (B, substeps, ...),
and keeps per game: whose turn it is, which drones touched the ball in this possession, who
touched it last, and on which side it is. Rules are decided with numpy over the batch; the only
Python loop is over the substeps of one control step, because a point ends at the substep where
its first fault happens.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from sim.spec import WorldSpec
from sim.world import Layout

MIN_ALTITUDE = 0.3  # a drone below this counts as on the ground
# One contact is one hit: a racket contact counts again only after this long without contact,
# so a ball resting (or micro-bouncing) on a racket is one hit, not fifty.
DEBOUNCE_S = 0.05
NO_TEAM = -1


class Reason(enum.StrEnum):
    """Why a point ended. Stable strings: the league stores and counts them."""

    DRONE_LOW = "drone_low"  # a drone touched the ground or flew below 0.3 m
    DRONE_CROSSED_NET = "drone_crossed_net"  # a drone crossed the net plane x = 0
    OUT_OF_TURN = "out_of_turn"  # a drone's second touch in a possession, or a touch owed to the other side
    WRONG_HIT = "wrong_hit"  # the ball touched a drone anywhere but its racket
    BALL_LANDED = "ball_landed"  # the ball landed in the team's own half
    BALL_OUT = "ball_out"  # the team touched the ball last and it landed out of the court
    BALL_IN_NET = "ball_in_net"  # the team touched the ball last and it hit the net
    SIMULTANEOUS_FAULTS = "simultaneous_faults"  # both teams faulted in one physics step: a draw
    TIME_LIMIT = "time_limit"  # 15 s without a fault: a draw
    PHYSICS_DIVERGED = "physics_diverged"  # the world's state blew up: a draw, the game is reset


REASONS: tuple[Reason, ...] = tuple(Reason)
REASON_CODE = {r: i for i, r in enumerate(REASONS)}
NONE_CODE = -1


@dataclass(frozen=True)
class EpisodeRecord:
    """A finished point."""

    winner: int | None  # 0, 1, or None for a draw
    reason: Reason
    team: int | None  # the team at fault (None for a draw)
    drone: int | None  # the drone at fault, when a drone did it
    time_s: float
    touches: tuple[int, int]  # legal racket hits per team

    @property
    def draw(self) -> bool:
        return self.winner is None

    def as_dict(self) -> dict:
        return {
            "winner": self.winner,
            "draw": self.draw,
            "reason": str(self.reason),
            "team": self.team,
            "drone": self.drone,
            "time_s": round(self.time_s, 4),
            "touches": list(self.touches),
        }


@dataclass
class RefereeStep:
    """What one control step decided, per game (B,) unless noted."""

    hits: np.ndarray  # (B, n) int: new racket hits per drone, legal or not
    legal_hits: np.ndarray  # (B, n) int: the legal ones
    crossed: np.ndarray  # bool: the ball crossed the net
    done: np.ndarray  # bool: the point ended
    winner: np.ndarray  # int: 0, 1, or -1 for a draw (valid where done)
    reason: np.ndarray  # int: index into REASONS (valid where done)
    fault_team: np.ndarray  # int: -1 for a draw
    fault_drone: np.ndarray  # int: -1 when no single drone did it
    time_s: np.ndarray  # float: when the point ended
    touches: np.ndarray  # (B, 2) int
    ball_at_end: np.ndarray  # (B, 3): the ball's position at the substep where the point ended

    def records(self) -> list[EpisodeRecord]:
        """Records of the games that ended in this step, in batch order."""
        return [self.record(int(b)) for b in np.flatnonzero(self.done)]

    def record(self, b: int) -> EpisodeRecord:
        winner, team, drone = int(self.winner[b]), int(self.fault_team[b]), int(self.fault_drone[b])
        return EpisodeRecord(
            winner=None if winner < 0 else winner,
            reason=REASONS[int(self.reason[b])],
            team=None if team < 0 else team,
            drone=None if drone < 0 else drone,
            time_s=float(self.time_s[b]),
            touches=(int(self.touches[b, 0]), int(self.touches[b, 1])),
        )


class Referee:
    """Rules state of B games; `start` begins points, `step` judges one control step."""

    def __init__(self, batch: int, layout: Layout, spec: WorldSpec, qpos_start: int = 1) -> None:
        self.batch, self.spec = batch, spec
        n = self.n = layout.n_drones
        self.layout = layout
        self.team_of = np.asarray(spec.teams, dtype=np.int64)  # (n,)
        self._team_mask = np.stack([self.team_of == 0, self.team_of == 1])  # (2, n)
        self.debounce = max(1, round(DEBOUNCE_S / spec.physics.dt))
        self.dt = spec.physics.dt
        # columns in the full state
        self.drone_x = qpos_start + 7 * np.arange(n)
        self.drone_z = self.drone_x + 2
        self.ball_x = qpos_start + 7 * n
        self.ball_y, self.ball_z = self.ball_x + 1, self.ball_x + 2
        self.court = spec.court
        self.turn = np.zeros(batch, dtype=np.int64)
        self.serving = np.zeros(batch, dtype=np.int64)
        self.touched = np.zeros((batch, n), dtype=bool)
        self.last_team = np.full(batch, NO_TEAM, dtype=np.int64)
        self.last_drone = np.full(batch, -1, dtype=np.int64)
        self.ball_side = np.zeros(batch, dtype=np.int64)
        self.in_serve = np.ones(batch, dtype=bool)
        self.racket_gap = np.full((batch, n), 1 << 20, dtype=np.int64)
        self.body_gap = np.full((batch, n), 1 << 20, dtype=np.int64)
        self.net_contact = np.zeros(batch, dtype=bool)
        self.ground_contact = np.zeros(batch, dtype=bool)
        self.touches = np.zeros((batch, 2), dtype=np.int64)
        self.steps = np.zeros(batch, dtype=np.int64)

    def start(self, games: np.ndarray, serving: np.ndarray, ball_x: np.ndarray) -> None:
        """Begins a point in the given games (indices), the ball owed to the serving team."""
        self.set_state(games, turn=serving, touched=np.zeros((len(games), self.n), dtype=bool),
                       last_team=np.full(len(games), NO_TEAM), ball_x=ball_x, in_serve=True)
        self.serving[games] = serving

    def set_state(self, games: np.ndarray, turn: np.ndarray, touched: np.ndarray, last_team: np.ndarray,
                  ball_x: np.ndarray, in_serve: bool | np.ndarray = False,
                  last_drone: np.ndarray | None = None) -> None:
        """Puts the given games in an arbitrary rules state (used by scenarios)."""
        self.turn[games] = turn
        self.touched[games] = touched
        self.last_team[games] = last_team
        self.last_drone[games] = -1 if last_drone is None else last_drone
        self.ball_side[games] = (np.asarray(ball_x) < 0).astype(np.int64)
        self.in_serve[games] = in_serve
        self.racket_gap[games] = 1 << 20
        self.body_gap[games] = 1 << 20
        self.net_contact[games] = False
        self.ground_contact[games] = False
        self.touches[games] = 0
        self.steps[games] = 0

    def _by_team(self, mask: np.ndarray) -> np.ndarray:
        """(B, n) drone mask to (B, 2): whether any drone of each team is in it."""
        return (mask[:, None, :] & self._team_mask[None]).any(axis=2)

    def _first_drone_by_team(self, mask: np.ndarray) -> np.ndarray:
        """(B, 2): the first drone index of each team in the mask (-1 if none)."""
        per_team = mask[:, None, :] & self._team_mask[None]  # (B, 2, n)
        return np.where(per_team.any(axis=2), per_team.argmax(axis=2), -1)

    def step(self, states: np.ndarray, sensors: np.ndarray) -> RefereeStep:
        """Judges one control step from states (B, S, nstate) and sensors (B, S, nsensor)."""
        batch, substeps = states.shape[:2]
        n, lay, court = self.n, self.layout, self.court
        rows = np.arange(batch)
        done = np.zeros(batch, dtype=bool)
        fault = np.zeros((batch, 2), dtype=bool)
        faults = _Faults(batch)
        end_substep = np.full(batch, substeps - 1, dtype=np.int64)
        hits = np.zeros((batch, n), dtype=np.int64)
        legal_hits = np.zeros((batch, n), dtype=np.int64)
        crossed = np.zeros(batch, dtype=bool)
        team_of = self.team_of

        # Whole-step views: (B, S, ...)
        racket = sensors[:, :, lay.ball_racket] > 0
        body = sensors[:, :, lay.ball_body] > 0
        net = sensors[:, :, lay.ball_net] > 0
        ground = sensors[:, :, lay.ball_ground] > 0
        drone_ground = sensors[:, :, lay.drone_ground] > 0
        drone_x = states[:, :, self.drone_x]
        low = (states[:, :, self.drone_z] < MIN_ALTITUDE) | drone_ground
        across = np.where(team_of == 0, drone_x < 0.0, drone_x > 0.0)
        ball_x = states[:, :, self.ball_x]
        ball_y = states[:, :, self.ball_y]

        for s in range(substeps):
            live = ~done
            # --- the ball crossing x = 0 hands the ball to the other side and resets the touches
            side = (ball_x[:, s] < 0.0).astype(np.int64)
            cross = live & (side != self.ball_side)
            if cross.any():
                crossed |= cross
                self.touched[cross] = False
                self.turn[cross] = side[cross]
                self.ball_side[cross] = side[cross]
                self.in_serve[cross] = False
            faults.begin(live)
            add = faults.add

            # --- racket hits, debounced
            contact = racket[:, s]
            new_hit = contact & (self.racket_gap >= self.debounce) & live[:, None]
            self.racket_gap = np.where(contact, 0, self.racket_gap + 1)
            if new_hit.any():
                hits += new_hit
                legal = new_hit & (team_of[None, :] == self.turn[:, None]) & ~self.touched
                illegal = new_hit & ~legal
                legal_hits += legal
                self.touched |= legal
                hitter = np.where(legal.any(axis=1), legal.argmax(axis=1), -1)
                has = hitter >= 0
                self.last_team[has] = team_of[hitter[has]]
                self.last_drone[has] = hitter[has]
                np.add.at(self.touches, (rows[has], team_of[hitter[has]]), 1)
                if illegal.any():
                    add(self._by_team(illegal), Reason.OUT_OF_TURN, self._first_drone_by_team(illegal))
            # --- wrong hits: the ball on a frame, debounced alike. A frame contact within a racket
            # contact of the same drone (or the debounce time after it) is part of that hit: a fast
            # ball sinks through the 4 cm disc (6 cm at 12 m/s) and reaches the frame below it.
            contact = body[:, s]
            new_wrong = contact & (self.body_gap >= self.debounce) & (self.racket_gap >= self.debounce) & live[:, None]
            self.body_gap = np.where(contact, 0, self.body_gap + 1)
            if new_wrong.any():
                add(self._by_team(new_wrong), Reason.WRONG_HIT, self._first_drone_by_team(new_wrong))
            # --- drones
            if low[:, s].any():
                add(self._by_team(low[:, s]), Reason.DRONE_LOW, self._first_drone_by_team(low[:, s]))
            if across[:, s].any():
                add(self._by_team(across[:, s]), Reason.DRONE_CROSSED_NET,
                    self._first_drone_by_team(across[:, s]))
            # --- the ball meeting the net or the ground (rising edges)
            hit_net = net[:, s] & ~self.net_contact & live
            self.net_contact = net[:, s]
            if hit_net.any():
                blamed = np.where(self.last_team >= 0, self.last_team, self.ball_side)
                add(_one_hot_team(hit_net, blamed), Reason.BALL_IN_NET)
            landed = ground[:, s] & ~self.ground_contact & live
            self.ground_contact = ground[:, s]
            if landed.any():
                inside = (np.abs(ball_x[:, s]) <= court.half_length) & (np.abs(ball_y[:, s]) <= court.half_width)
                half = self.ball_side
                out_blamed = np.where(self.last_team >= 0, self.last_team, half)
                add(_one_hot_team(landed & inside, half), Reason.BALL_LANDED)
                add(_one_hot_team(landed & ~inside, out_blamed), Reason.BALL_OUT)
            # --- settle the points that ended at this substep
            ended = faults.new.any(axis=1)
            if ended.any():
                fault |= faults.new
                done |= ended
                end_substep[ended] = s

        both = fault.all(axis=1)
        one = done & ~both
        at_fault = np.where(fault[:, 0], 0, 1)
        winner = np.where(one, 1 - at_fault, -1)
        reason = np.where(one, faults.reason[rows, at_fault], REASON_CODE[Reason.SIMULTANEOUS_FAULTS])
        team = np.where(one, at_fault, -1)
        drone = np.where(one, faults.drone[rows, at_fault], -1)
        time_s = (self.steps * substeps + end_substep + 1) * self.dt
        self.steps += 1
        timeout = ~done & (self.steps >= self.spec.physics.episode_steps)
        if timeout.any():
            done |= timeout
            reason = np.where(timeout, REASON_CODE[Reason.TIME_LIMIT], reason)
        ball_at_end = states[rows, end_substep][:, self.ball_x : self.ball_x + 3]
        return RefereeStep(hits, legal_hits, crossed, done, winner, reason, team, drone, time_s,
                           self.touches.copy(), ball_at_end)


class _Faults:
    """Faults per game and team: the first reason a team commits in a substep sticks."""

    def __init__(self, batch: int) -> None:
        self.reason = np.full((batch, 2), NONE_CODE, dtype=np.int64)
        self.drone = np.full((batch, 2), -1, dtype=np.int64)
        self.new = np.zeros((batch, 2), dtype=bool)
        self.live = np.ones(batch, dtype=bool)

    def begin(self, live: np.ndarray) -> None:
        self.new = np.zeros_like(self.new)
        self.live = live

    def add(self, by_team: np.ndarray, reason: Reason, drone: np.ndarray | None = None) -> None:
        """by_team (B, 2): these teams commit this fault; drone (B, 2): which drone, if one did."""
        fresh = by_team & ~self.new & self.live[:, None]
        self.reason[fresh] = REASON_CODE[reason]
        if drone is not None:
            self.drone[fresh] = drone[fresh]
        self.new |= fresh


def _one_hot_team(mask: np.ndarray, team: np.ndarray) -> np.ndarray:
    """(B,) mask and (B,) team to (B, 2)."""
    return np.stack([mask & (team == 0), mask & (team == 1)], axis=1)
