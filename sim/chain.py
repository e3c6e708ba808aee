"""A one-sided rally chain of frozen Stage I skills: the number that says whether Stage II can learn.

Two openings. From the serve (`RallyChain`): one world per episode with the other team's server
(drone 0, team 1) and our receiver, setter and attacker (drones 1-3, team 0); episodes start just
after the frozen Serve's hit (the bank the Receive skill trains on). From the attack
(`DefenceChain`): the other team's setter and attacker (drones 0-1) and our passer, setter and
attacker (drones 2-4); episodes start just after the frozen Attack's hit (Pass's bank, the side
it was aimed at shown to the passer), and the first link is the pass.

Each drone plays its ball skill from the moment the previous touch was made (the first touch from
the other team's hit, Set from the first touch, Attack from the set, as in their training: each
starts from a bank of states recorded just after the previous skill's hit) and its hover after
its own hit; until its turn it is held at its start by a position controller.

Links are judged as the skills' own success tests:
- receive (pass): a legal hit after which the ball (ballistic, predicted once it is clear of the racket)
  comes down through 2.2 m within 1.0 m of the setter zone (1.5, -1.5);
- set: the same for 3.6 m and the attack zone (1.5, 1.5);
- attack: the ball lands in the other half on the requested side without touching the net.
A link's rate is counted over the episodes in which the previous link succeeded.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from sim.ballistics import predicted_crossing
from sim.errors import UserError
from sim.observations import ball_skill_obs, drone_states, position_obs
from sim.referee import REASON_CODE, REASONS, Reason
from sim.tasks import (
    Attack,
    AttackHover,
    BallTask,
    Pass,
    PassHover,
    Policy,
    Receive,
    ReceiveHover,
    Serve,
    Set,
    SetHover,
)

SETTER_START = ((1.9, -2.1, 1.7), (2.1, -1.9, 1.9))  # SecPass's start, docs/rules.md


@dataclass
class ChainResult:
    episodes: int
    links: tuple[str, ...]
    attempts: dict[str, int] = field(default_factory=dict)  # episodes in which the link was played
    given_previous: dict[str, int] = field(default_factory=dict)  # episodes whose previous link succeeded
    successes: dict[str, int] = field(default_factory=dict)  # ... and in which this link succeeded too
    errors: dict[str, list[float]] = field(default_factory=dict)  # target misses (m) of played links
    endings: dict[str, int] = field(default_factory=dict)  # how the rallies ended

    def summary(self) -> dict:
        links = {}
        for name in self.links:
            given, ok = self.given_previous.get(name, 0), self.successes.get(name, 0)
            errors = self.errors.get(name, [])
            links[name] = {"given_previous": given, "succeeded": ok,
                           "rate_given_previous": ok / given if given else None,
                           "played": self.attempts.get(name, 0),
                           "median_target_error_m": float(np.median(errors)) if errors else None}
        return {"episodes": self.episodes, "links": links,
                "whole_chain_rate": self.successes.get("attack", 0) / self.episodes,
                "endings": dict(sorted(self.endings.items()))}


class RallyChain(BallTask):
    """B worlds of the chain from the serve. `policies` maps each name in `skills()` to a frozen
    callable. The other team's drones (the SOURCE task's) come first, then our first toucher,
    setter and attacker."""

    name = "chain"
    obs_dim = 0
    teams = (1, 0, 0, 0)
    episode_s = 8.0
    SOURCE: ClassVar[type[BallTask]] = Serve
    FIRST: ClassVar[type[BallTask]] = Receive  # the first touch: its task, its hover
    FIRST_HOVER: ClassVar[type[BallTask]] = ReceiveHover
    held = (0,)  # the other team's drones, after its hit

    @classmethod
    def links(cls) -> tuple[str, ...]:
        return (cls.FIRST.name, "set", "attack")

    @classmethod
    def skills(cls) -> tuple[str, ...]:
        """Every frozen skill the chain plays: the other team's, then ours with their hovers."""
        ours = (cls.FIRST.name, cls.FIRST_HOVER.name, "set", "set_hover", "attack", "attack_hover")
        return (*dict.fromkeys((cls.SOURCE.name, *cls.SOURCE.chained, *ours)),)

    def __init__(self, batch: int, policies: Mapping[str, Policy], seed: int = 0, nthread: int | None = None,
                 bank_size: int = 2048) -> None:
        missing = [name for name in self.skills() if name not in policies]
        if missing:
            raise UserError(f"the rally chain needs the frozen skills {list(self.skills())}; missing: {missing}")
        self.policies: dict[str, Callable] = dict(policies)
        super().__init__(batch, seed=seed, nthread=nthread, partners=policies, bank_size=bank_size)

    def setup(self) -> None:
        super().setup()
        self.setup_source_bank(self.SOURCE)
        b = self.batch
        self.touched_by = np.zeros((b, self.n), dtype=bool)  # legal hits of each drone this episode
        self.side = np.zeros(b, dtype=np.int64)
        self.waiting = np.zeros((b, self.n), dtype=bool)  # hit, ball still on the racket
        self.set_on = np.zeros(b, dtype=bool)  # the first touch is clear of the racket: the setter plays
        self.judged = {name: np.zeros(b, dtype=bool) for name in self.links()}
        self.ok = {name: np.zeros(b, dtype=bool) for name in self.links()}
        self.miss = {name: np.full(b, np.nan) for name in self.links()}
        self.ending = np.full(b, -1, dtype=np.int64)

    def start(self, worlds):
        count = worlds.size
        rows = self.start_after_source(worlds)
        qpos, qvel = self.sim.qpos(rows), self.sim.qvel(rows)
        first, setter, attacker = self.ours()
        self.noisy_drone(qpos, qvel, first, self.uniform(*self.FIRST.TOUCHER_START, count))
        self.noisy_drone(qpos, qvel, setter, self.uniform(*SETTER_START, count))
        self.noisy_drone(qpos, qvel, attacker, self.uniform(*Attack.ATTACKER_START, count))
        self.side[worlds] = self.rng.integers(0, 2, size=count)
        return rows

    def reset_worlds(self, worlds: np.ndarray) -> None:
        super().reset_worlds(worlds)
        self.touched_by[worlds] = False
        self.waiting[worlds] = False
        self.set_on[worlds] = False
        for name in self.links():
            self.judged[name][worlds] = False
            self.ok[name][worlds] = False
            self.miss[name][worlds] = np.nan
        self.ending[worlds] = -1

    # ------------------------------------------------------------------------------ control
    def states(self) -> np.ndarray:
        return drone_states(self.sim.qpos(), self.sim.qvel(), self.sim.act(), self.n)

    def ours(self) -> tuple[int, int, int]:
        """Our first toucher, setter and attacker: after the other team's drones."""
        k = len(self.SOURCE.teams)
        return k, k + 1, k + 2

    def controls(self) -> np.ndarray:
        """(B, n, 4): every drone's action for this step."""
        full = np.zeros((self.batch, self.n, 4))
        everyone = np.arange(self.batch)
        for drone in self.held:
            full[:, drone] = self.hold_drone(drone, everyone, self.hold[:, drone])
        states = self.states()
        ball, vel = self.ball()
        first, setter, attacker = self.ours()
        previous = {first: np.ones(self.batch, dtype=bool), setter: self.set_on, attacker: self.touched_by[:, setter]}
        skill = {first: (self.FIRST.name, self.flag if self.flag.shape[1] else None), setter: ("set", None),
                 attacker: ("attack", np.eye(2)[self.side])}
        hover = {first: self.FIRST_HOVER, setter: SetHover, attacker: AttackHover}
        for drone in self.ours():
            name, extra = skill[drone]
            own = self.touched_by[:, drone]
            playing = previous[drone] & ~own
            waiting = ~previous[drone] & ~own
            if waiting.any():
                idx = np.flatnonzero(waiting)
                full[idx, drone] = self.hold_drone(drone, idx, self.hold[idx, drone])
            if playing.any():
                idx = np.flatnonzero(playing)
                obs = ball_skill_obs(states[idx, drone], ball[idx], vel[idx], np.ones(idx.size, dtype=bool),
                                     None if extra is None else extra[idx])
                full[idx, drone] = self.policies[name](obs)
            if own.any():
                idx = np.flatnonzero(own)
                post = np.broadcast_to(hover[drone].declaration.post, (idx.size, 3))
                full[idx, drone] = self.policies[hover[drone].name](position_obs(states[idx, drone], post))
        return full

    def step_chain(self) -> np.ndarray:
        """One control step of every world; returns the worlds whose rally ended (before reset)."""
        out = self.sim.step(np.clip(self.controls(), -1.0, 1.0))
        self.t += 1
        judged = self.referee.step(out.states, out.sensors)
        ball, vel = self.ball()
        racket = self.sim.last_sensors[:, :, self.sim.layout.ball_racket]  # (B, substeps, n)
        first, setter, attacker = self.ours()
        for drone in self.ours():
            self.waiting[:, drone] |= (judged.legal_hits[:, drone] > 0) & ~self.touched_by[:, drone]
            self.touched_by[:, drone] |= judged.legal_hits[:, drone] > 0
        for name, drone, height, target in ((self.FIRST.name, first, self.FIRST.TARGET_HEIGHT, self.FIRST.TARGET),
                                            ("set", setter, Set.TARGET_HEIGHT, Set.TARGET)):
            clear = self.waiting[:, drone] & (racket[:, :, drone] == 0).all(axis=1) & ~self.judged[name]
            if clear.any():
                xy, reaches = predicted_crossing(ball[clear], vel[clear], height)
                miss = np.linalg.norm(xy - np.asarray(target), axis=1)
                self.judged[name][clear] = True
                self.miss[name][clear] = np.where(reaches, miss, np.nan)
                self.ok[name][clear] = reaches & (miss <= Receive.SUCCESS_RADIUS) & ~judged.done[clear]
            self.waiting[clear, drone] = False
        self.set_on |= self.judged[self.FIRST.name] | self.touched_by[:, setter]
        done = judged.done | out.diverged | (self.t >= self.max_steps)
        attacked = done & self.touched_by[:, attacker]
        landed = (judged.reason == REASON_CODE[Reason.BALL_LANDED]) & (judged.fault_team == 1)
        right = np.sign(judged.ball_at_end[:, 1]) == np.sign(Attack.ANCHORS[self.side][:, 1])
        self.judged["attack"] |= attacked
        self.ok["attack"] |= attacked & landed & right
        anchor_miss = np.linalg.norm(judged.ball_at_end[:, :2] - Attack.ANCHORS[self.side], axis=1)
        self.miss["attack"] = np.where(attacked & landed, anchor_miss, self.miss["attack"])
        self.ending = np.where(judged.done, judged.reason, np.where(done, -2, self.ending))
        return np.flatnonzero(done)


class DefenceChain(RallyChain):
    """B worlds of the chain from the other team's attack: our pass, set and attack."""

    teams = (1, 1, 0, 0, 0)
    SOURCE = Attack
    FIRST = Pass
    FIRST_HOVER = PassHover
    held = (0, 1)


OPENINGS: dict[str, type[RallyChain]] = {"serve": RallyChain, "attack": DefenceChain}


def chain_class(opening: str) -> type[RallyChain]:
    try:
        return OPENINGS[opening]
    except KeyError:
        raise UserError(f"unknown chain opening {opening!r}; known: {sorted(OPENINGS)}") from None


def run_chain(policies: Mapping[str, Policy], episodes: int, seed: int = 0, nthread: int | None = None,
              bank_size: int = 2048, opening: str = "serve") -> ChainResult:
    """`episodes` rallies, one per world (deterministic frozen skills), from the other team's
    `opening` hit ("serve": receive, set, attack; "attack": pass, set, attack)."""
    cls = chain_class(opening)
    chain = cls(episodes, policies, seed=seed, nthread=nthread, bank_size=bank_size)
    result = ChainResult(episodes, cls.links())
    finished = np.zeros(episodes, dtype=bool)
    while not finished.all():
        ended = chain.step_chain()
        ended = ended[~finished[ended]]
        previous = np.ones(ended.size, dtype=bool)
        for name in cls.links():
            played = chain.judged[name][ended]
            ok = chain.ok[name][ended]
            result.attempts[name] = result.attempts.get(name, 0) + int(played.sum())
            result.given_previous[name] = result.given_previous.get(name, 0) + int(previous.sum())
            result.successes[name] = result.successes.get(name, 0) + int((previous & ok).sum())
            misses = chain.miss[name][ended]
            result.errors.setdefault(name, []).extend(misses[played & np.isfinite(misses)].tolist())
            previous = previous & ok
        for code in chain.ending[ended]:
            why = "time_limit" if code < 0 else REASONS[code].value
            result.endings[why] = result.endings.get(why, 0) + 1
        finished[ended] = True
        chain.reset_worlds(ended)
    chain.close()
    return result
