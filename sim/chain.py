"""A one-sided rally chain of frozen Stage I skills: the number that says whether Stage II can learn.

One world per episode with the other team's server (drone 0, team 1) and our receiver, setter
and attacker (drones 1-3, team 0). Episodes start just after the frozen Serve's hit (the bank the
Receive skill trains on). Each drone plays its ball skill from the moment the previous touch was
made (Receive from the serve, Set from the receive, Attack from the set, as in their training: each
starts from a bank of states recorded just after the previous skill's hit) and its hover after its own hit;
until its turn it is held at its start by a position controller.

Links are judged as the skills' own success tests:
- receive: a legal hit after which the ball (ballistic, predicted once it is clear of the racket)
  comes down through 2.2 m within 1.0 m of the setter zone (1.5, -1.5);
- set: the same for 3.6 m and the attack zone (1.5, 1.5);
- attack: the ball lands in the other half on the requested side without touching the net.
A link's rate is counted over the episodes in which the previous link succeeded.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from sim.errors import UserError
from sim.observations import drone_states
from sim.referee import Reason
from sim.tasks import (
    Attack,
    AttackHover,
    BallTask,
    Policy,
    Receive,
    ReceiveHover,
    Serve,
    Set,
    SetHover,
    _code,
    ball_skill_obs,
    position_obs,
    predicted_crossing,
    record_hit_bank,
)

LINKS = ("receive", "set", "attack")
SKILLS = ("serve", "receive", "receive_hover", "set", "set_hover", "attack", "attack_hover")
SETTER_START = ((1.9, -2.1, 1.7), (2.1, -1.9, 1.9))  # SPEC section 5, SecPass


@dataclass
class ChainResult:
    episodes: int
    attempts: dict[str, int] = field(default_factory=dict)  # episodes in which the link was played
    given_previous: dict[str, int] = field(default_factory=dict)  # episodes whose previous link succeeded
    successes: dict[str, int] = field(default_factory=dict)  # ... and in which this link succeeded too
    errors: dict[str, list[float]] = field(default_factory=dict)  # target misses (m) of played links
    endings: dict[str, int] = field(default_factory=dict)  # how the rallies ended

    def summary(self) -> dict:
        links = {}
        for name in LINKS:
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
    """B worlds of the chain. `policies` maps each name in SKILLS to a frozen callable."""

    name = "chain"
    obs_dim = 0
    teams = (1, 0, 0, 0)
    trained = 1
    episode_s = 8.0
    ROLES = {"receive": 1, "set": 2, "attack": 3}

    def __init__(self, batch: int, policies: Mapping[str, Policy], seed: int = 0, nthread: int | None = None,
                 bank_size: int = 2048) -> None:
        missing = [name for name in SKILLS if name not in policies]
        if missing:
            raise UserError(f"the rally chain needs the frozen skills {list(SKILLS)}; missing: {missing}")
        self.policies: dict[str, Callable] = dict(policies)
        super().__init__(batch, seed=seed, nthread=nthread, partners=policies, bank_size=bank_size)

    def setup(self) -> None:
        super().setup()
        rows = record_hit_bank(Serve, self.policies["serve"], self.bank_size,
                               seed=int(self.rng.integers(1 << 31)), clear_of_racket=True)
        self.bank = self.transplant(rows, Serve.teams, mirror=True)
        b = self.batch
        self.touched_by = np.zeros((b, self.n), dtype=bool)  # legal hits of each drone this episode
        self.side = np.zeros(b, dtype=np.int64)
        self.waiting = np.zeros((b, self.n), dtype=bool)  # hit, ball still on the racket
        self.set_on = np.zeros(b, dtype=bool)  # the received ball is clear of the racket: the setter plays
        self.judged = {name: np.zeros(b, dtype=bool) for name in LINKS}
        self.ok = {name: np.zeros(b, dtype=bool) for name in LINKS}
        self.miss = {name: np.full(b, np.nan) for name in LINKS}
        self.ending = np.full(b, -1, dtype=np.int64)

    def start(self, worlds):
        count = worlds.size
        rows = self.bank[self.rng.integers(0, len(self.bank), size=count)].copy()
        qpos, qvel = self.sim.qpos(rows), self.sim.qvel(rows)
        self.noisy_drone(qpos, qvel, 1, self.uniform(*Receive.TOUCHER_START, count))
        self.noisy_drone(qpos, qvel, 2, self.uniform(*SETTER_START, count))
        self.noisy_drone(qpos, qvel, 3, self.uniform(*Attack.ATTACKER_START, count))
        touched = np.zeros((count, self.n), dtype=bool)
        touched[:, 0] = True
        self.referee.set_state(worlds, turn=np.ones(count, dtype=np.int64), touched=touched,
                               last_team=np.ones(count, dtype=np.int64), ball_x=qpos[:, 7 * self.n],
                               last_drone=np.zeros(count, dtype=np.int64))
        self.side[worlds] = self.rng.integers(0, 2, size=count)
        return rows

    def reset_worlds(self, worlds: np.ndarray) -> None:
        super().reset_worlds(worlds)
        self.touched_by[worlds] = False
        self.waiting[worlds] = False
        self.set_on[worlds] = False
        for name in LINKS:
            self.judged[name][worlds] = False
            self.ok[name][worlds] = False
            self.miss[name][worlds] = np.nan
        self.ending[worlds] = -1

    # ------------------------------------------------------------------------------ control
    def states(self) -> np.ndarray:
        return drone_states(self.sim.qpos(), self.sim.qvel(), self.sim.act(), self.n)

    def controls(self) -> np.ndarray:
        """(B, n, 4): every drone's action for this step."""
        full = np.zeros((self.batch, self.n, 4))
        everyone = np.arange(self.batch)
        full[:, 0] = self.hold_drone(0, everyone, self.hold[:, 0])
        states = self.states()
        ball, vel = self.ball()
        previous = {1: np.ones(self.batch, dtype=bool), 2: self.set_on, 3: self.touched_by[:, 2]}
        skill = {1: ("receive", None), 2: ("set", None), 3: ("attack", np.eye(2)[self.side])}
        hover = {1: ReceiveHover, 2: SetHover, 3: AttackHover}
        for drone in (1, 2, 3):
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
        for drone in (1, 2, 3):
            self.waiting[:, drone] |= (judged.legal_hits[:, drone] > 0) & ~self.touched_by[:, drone]
            self.touched_by[:, drone] |= judged.legal_hits[:, drone] > 0
        for name, drone, height, target in (("receive", 1, Receive.TARGET_HEIGHT, Receive.TARGET),
                                            ("set", 2, Set.TARGET_HEIGHT, Set.TARGET)):
            clear = self.waiting[:, drone] & (racket[:, :, drone] == 0).all(axis=1) & ~self.judged[name]
            if clear.any():
                xy, reaches = predicted_crossing(ball[clear], vel[clear], height)
                miss = np.linalg.norm(xy - np.asarray(target), axis=1)
                self.judged[name][clear] = True
                self.miss[name][clear] = np.where(reaches, miss, np.nan)
                self.ok[name][clear] = reaches & (miss <= Receive.SUCCESS_RADIUS) & ~judged.done[clear]
            self.waiting[clear, drone] = False
        self.set_on |= self.judged["receive"] | self.touched_by[:, 2]
        done = judged.done | out.diverged | (self.t >= self.max_steps)
        attacked = done & self.touched_by[:, 3]
        landed = (judged.reason == _code(Reason.BALL_LANDED)) & (judged.fault_team == 1)
        right = np.sign(judged.ball_at_end[:, 1]) == np.sign(Attack.ANCHORS[self.side][:, 1])
        self.judged["attack"] |= attacked
        self.ok["attack"] |= attacked & landed & right
        anchor_miss = np.linalg.norm(judged.ball_at_end[:, :2] - Attack.ANCHORS[self.side], axis=1)
        self.miss["attack"] = np.where(attacked & landed, anchor_miss, self.miss["attack"])
        self.ending = np.where(judged.done, judged.reason, np.where(done, -2, self.ending))
        return np.flatnonzero(done)


def run_chain(policies: Mapping[str, Policy], episodes: int, seed: int = 0, nthread: int | None = None,
              bank_size: int = 2048) -> ChainResult:
    """`episodes` rallies, one per world (deterministic frozen skills)."""
    chain = RallyChain(episodes, policies, seed=seed, nthread=nthread, bank_size=bank_size)
    result = ChainResult(episodes)
    finished = np.zeros(episodes, dtype=bool)
    reasons = tuple(Reason)
    while not finished.all():
        ended = chain.step_chain()
        ended = ended[~finished[ended]]
        previous = np.ones(ended.size, dtype=bool)
        for name in LINKS:
            played = chain.judged[name][ended]
            ok = chain.ok[name][ended]
            result.attempts[name] = result.attempts.get(name, 0) + int(played.sum())
            result.given_previous[name] = result.given_previous.get(name, 0) + int(previous.sum())
            result.successes[name] = result.successes.get(name, 0) + int((previous & ok).sum())
            misses = chain.miss[name][ended]
            result.errors.setdefault(name, []).extend(misses[played & np.isfinite(misses)].tolist())
            previous = previous & ok
        for code in chain.ending[ended]:
            why = "time_limit" if code < 0 else reasons[code].value
            result.endings[why] = result.endings.get(why, 0) + 1
        finished[ended] = True
        chain.reset_worlds(ended)
    chain.close()
    return result
