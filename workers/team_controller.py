"""`TeamController`: both teams' drones in B games, played by the high levels of their seats
(`workers.hierarchy`). It keeps every seat's choices, asks a seat's high level only at events,
applies the serve override, and turns choices into PRT actions each 50 Hz step: only each drone's
active skill runs, and drones that run the same skill (across games and both teams) share one
forward pass of that skill.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from sim.errors import UserError
from sim.game import GameStep
from sim.observations import TeamView, high_level_obs
from sim.options import DEFAULT_POOL, RECEIVER_READY, SERVE_ANCHOR, SERVE_POST, SkillPool, skill_obs
from sim.spec import HOVER_ACTION, ROLES
from workers.hierarchy import TEAM, HighLevel, Policy


class TeamController:
    """Both teams' drones in B games, driven by the high levels of the seats it controls.

    Per step: `observe(step)` takes the game's step (hits, crossings, resets); `act(view, ...)`
    asks each seat's high level where an event happened (or a point began), then returns the
    PRT actions (B, 6, 4) of the controlled seats (others hover open-loop)."""

    def __init__(self, batch: int, skills: Mapping[str, Policy], pool: SkillPool = DEFAULT_POOL) -> None:
        missing = [name for name in pool.skills() if name not in skills]
        if missing:
            raise UserError(f"the skill pool plays {list(pool.skills())}; missing: {missing}")
        self.batch, self.pool = batch, pool
        self.names = pool.skills()  # network keys; each runs its base skill's observation layout
        self.base = [pool.base_skill(name) for name in self.names]
        self.skills = [skills[name] for name in self.names]
        sid = {name: i for i, name in enumerate(self.names)}
        width = max(pool.head_sizes)
        # per role and option: skill id, target, side
        self.option_skill = np.zeros((TEAM, width), dtype=np.int64)
        self.option_target = np.zeros((TEAM, width, 3))
        self.option_side = np.zeros((TEAM, width), dtype=np.int64)
        for r, head in enumerate(pool.heads):
            for k, option in enumerate(head):
                self.option_skill[r, k] = sid[option.key]
                self.option_target[r, k] = option.target or (0.0, 0.0, 0.0)
                self.option_side[r, k] = option.side or 0
        self.sid = sid
        self.choice = np.zeros((batch, 2, TEAM), dtype=np.int64)
        self.pending = np.ones(batch, dtype=bool)  # an event since the last decision
        self.hit_open = np.zeros(batch, dtype=bool)  # a racket hit whose ball is still on the racket
        self.serve_on = np.ones(batch, dtype=bool)  # the serve override holds
        self.served = np.zeros(batch, dtype=bool)  # the server has hit
        self.serving = np.zeros(batch, dtype=np.int64)
        self.anchor = np.broadcast_to(np.array([*SERVE_ANCHOR, 0.0]), (batch, 2, 3)).copy()  # serve aims (team frame)
        self.decisions = 0  # high-level calls made (rows asked)
        self.last_skill = np.zeros((batch, 2, TEAM), dtype=np.int64)
        self.last_decisions: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    # ------------------------------------------------------------------------------ events
    def new_points(self, games: np.ndarray, serving: np.ndarray) -> None:
        """Points began in `games` with `serving` teams: the override holds again, and heads decide."""
        games = np.asarray(games, dtype=np.int64)
        self.serve_on[games] = True
        self.served[games] = False
        self.hit_open[games] = False
        self.serving[games] = serving
        self.pending[games] = True

    def observe(self, step: GameStep, serving: np.ndarray) -> None:
        """After a game step: the serve's progress, and which games had an event. `serving` (B,) is
        the game's serving team after the step (new points where it reset)."""
        legal = step.judged.legal_hits > 0  # (B, 6) world order
        rows = np.arange(self.batch)
        server = TEAM * self.serving
        self.served |= legal[rows, server]
        receiving = 1 - self.serving
        by_receivers = legal.reshape(self.batch, 2, TEAM)[rows, receiving].any(axis=1)
        self.serve_on &= ~by_receivers
        # A hit is an event once the ball has left the racket: then its flight is known (the
        # skills chained after a hit were trained from that moment on, from banks recorded there).
        self.hit_open |= (step.hits > 0).any(axis=1)
        left = self.hit_open & ~step.on_racket
        self.hit_open &= step.on_racket
        self.pending |= step.reset | step.crossed | left
        ended = np.flatnonzero(step.reset)
        if ended.size:
            self.new_points(ended, serving[ended])

    def decide(self, view: TeamView, seat_player: np.ndarray, players: list[HighLevel | None]
               ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Asks the high level of each controlled seat of the games with an event; returns
        (games, teams, choices) of the decisions made."""
        made = []
        games = np.flatnonzero(self.pending)
        if games.size == 0:
            return made
        obs, sizes = None, np.asarray(self.pool.head_sizes)
        for k, player in enumerate(players):
            if player is None:
                continue
            g, t = np.nonzero(seat_player[games] == k)
            if g.size == 0:
                continue
            g = games[g]
            if obs is None:
                obs = high_level_obs(view)
            choices = player.options(obs[g, t], g * 2 + t)
            if choices.shape != (g.size, TEAM) or (choices < 0).any() or (choices >= sizes).any():
                raise UserError(f"{player.kind} high level chose {choices.shape} options outside heads {list(sizes)}")
            self.choice[g, t] = choices
            anchor = player.serve_anchor(g * 2 + t)
            self.anchor[g, t, :2] = SERVE_ANCHOR if anchor is None else anchor
            self.decisions += g.size
            made.append((g, t, choices))
        self.pending[games] = False
        return made

    # ------------------------------------------------------------------------------ skills
    def assignments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per game, team and role: the skill id, its target (team frame) and side, after the
        serve override."""
        roles = np.arange(TEAM)[None, None, :]
        skill = self.option_skill[roles, self.choice]  # (B, 2, 3)
        target = self.option_target[roles, self.choice].copy()
        side = self.option_side[roles, self.choice]
        on = np.flatnonzero(self.serve_on)
        if on.size:
            server, receiver = self.serving[on], 1 - self.serving[on]
            served = self.served[on]
            skill[on, server, 0] = np.where(served, self.sid["serve_hover"], self.sid["serve"])
            target[on, server, 0] = np.where(served[:, None], SERVE_POST, self.anchor[on, server])
            skill[on, receiver, 0] = np.where(served, self.sid["receive"], self.sid["goto"])
            target[on, receiver, 0] = RECEIVER_READY
        return skill, target, side

    def act(self, view: TeamView, seat_player: np.ndarray | None = None,
            players: list[HighLevel | None] | None = None) -> np.ndarray:
        """(B, 6, 4) PRT actions. `seat_player` (B, 2) names each seat's entry in `players`
        (None entries and seats of -1 are not controlled: they get the hover action)."""
        if seat_player is None:
            seat_player = np.zeros((self.batch, 2), dtype=np.int64)
        self.last_decisions = self.decide(view, seat_player, players) if players is not None else []
        controlled = seat_player >= 0
        if players is not None:
            controlled &= np.asarray([p is not None for p in players])[np.maximum(seat_player, 0)]
        skill, target, side = self.assignments()
        self.last_skill = skill
        actions = np.full((self.batch, 2, TEAM, 4), HOVER_ACTION)
        live = np.broadcast_to(controlled[:, :, None], skill.shape)
        overrides = [(k, p.skills) for k, p in enumerate(players or []) if p is not None and p.skills]
        for s in np.unique(skill[live]):
            g, t, r = np.nonzero(live & (skill == s))
            obs = skill_obs(self.base[s], view, g, t, r, target[g, t, r], side[g, t, r])
            shared = np.ones(g.size, dtype=bool)
            for k, own in overrides:
                if self.names[s] in own:
                    mine = seat_player[g, t] == k
                    if mine.any():
                        actions[g[mine], t[mine], r[mine]] = own[self.names[s]](obs[mine], g[mine], t[mine], r[mine])
                        shared &= ~mine
            if shared.any():
                actions[g[shared], t[shared], r[shared]] = self.skills[s](obs[shared])
        return np.clip(actions, -1.0, 1.0).reshape(self.batch, 2 * TEAM, 4)

    def describe(self, choices: np.ndarray) -> dict[str, str]:
        """Option names of one seat's choices (3,), for replays."""
        return {ROLES[r]: self.pool.heads[r][int(c)].name for r, c in enumerate(choices)}
