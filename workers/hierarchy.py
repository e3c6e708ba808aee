"""The high levels of live 3v3 play and the skill pool they play in.

A high level (`HighLevel`) chooses, for the (game, team) seats it plays, one option per role head
(`sim.options`); it is asked only at events: a point's start, any racket hit (at the step the
ball leaves the racket, when its flight is known), and the ball crossing the net.
`workers.team_controller.TeamController` asks them and turns their choices into actions.

High levels here: `Bot` (rule-based, every possession of a rally), `PaperBot` (the paper's
rule-based baseline: one exchange per point, then hover), `RandomHighLevel` (uniform over each
head's options: Stage II's first population member) and `LearnedHighLevel` (a `HighLevelPolicy`
checkpoint). A side of a matchup names one by a picklable spec: {"kind": "bot"}, {"kind": "paper_bot"},
{"kind": "random"} or {"kind": "high_level", "path": ...}; flat policies stay `PolicyState`s.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from sim.ballistics import predicted_crossing
from sim.errors import UserError
from sim.observations import HL_BALL_POS, HL_BALL_VEL, HL_IN_SERVE, HL_OWN_HALF, HL_OWN_TOUCHED
from sim.options import DEFAULT_POOL, SkillPool, grown_pool
from sim.spec import ROLES
from workers import highlevel
from workers.config import SkillTrainConfig
from workers.sides import HIGH_LEVEL_KINDS
from workers.skills import load_skills

Policy = Callable[[np.ndarray], np.ndarray]
# A network one high level plays instead of the pool's for its own drones: (obs, games, teams, roles) -> actions
SkillOverride = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
TEAM = len(ROLES)

PASS_HEIGHT = 1.0  # where the Bot reads the side a ball comes down on


class HighLevel:
    """Chooses one option per role head for the seats it plays. `seats` (N,) identify (game, team)
    pairs (game * 2 + team) for high levels that keep memory per seat."""

    kind: str = "high_level"
    # networks (by pool key) its drones run instead of the pool's: Stage III's candidate plays its
    # refined skill this way, in the live game or under training
    skills: Mapping[str, SkillOverride] = {}
    # per head, the index in the pool played of each option of the high level's own pool, where
    # that pool is not a prefix of the one played (`pool_of`: sides whose pools grew apart)
    remap: tuple[np.ndarray, ...] | None = None

    def choose(self, obs: np.ndarray, seats: np.ndarray) -> np.ndarray:
        """(N, heads) option indices for team observations obs (N, 100)."""
        raise NotImplementedError

    def options(self, obs: np.ndarray, seats: np.ndarray) -> np.ndarray:
        """`choose`'s picks as indices of the pool played (its own pool's, mapped by `remap`)."""
        picks = np.asarray(self.choose(obs, seats), dtype=np.int64)
        if self.remap is None:
            return picks
        return np.stack([m[picks[:, h]] for h, m in enumerate(self.remap)], -1)

    def new_points(self, seats: np.ndarray) -> None:
        """The points of these seats ended; new ones begin."""

    def serve_anchor(self, seats: np.ndarray) -> np.ndarray | None:
        """(N, 2) where these seats' serves aim (team frame), or None for the live game's SERVE_ANCHOR.
        Asked at each decision; the one made at a point's start holds for its serve."""
        return None


class RandomHighLevel(HighLevel):
    """Uniformly random over each head's options (every option is legal at every event)."""

    kind = "random"

    def __init__(self, pool: SkillPool = DEFAULT_POOL, seed: int = 0) -> None:
        self.sizes = np.asarray(pool.head_sizes)
        self.rng = np.random.default_rng(seed)

    def choose(self, obs, seats):
        return self.rng.integers(0, self.sizes, size=(len(obs), len(self.sizes)))


class Bot(HighLevel):
    """A rule-based team that plays every possession of a rally, from the team observation alone.

    With no touch of its own team yet: FirstPass passes when the ball is in its half or will come
    down there (ballistic prediction), toward the side it comes down on, and otherwise waits at
    the middle (goto middle); SecPass and Att go to their posts (as they do while their team
    serves). After its FirstPass's touch SecPass sets; after SecPass's touch Att attacks,
    alternating left and right per seat from a side drawn per seat (seeded), so that a game's first
    point meets the same Bot as its later ones and a matchup's figure does not depend on how many
    points each game plays. Drones that have played hover at their posts. The serve override plays
    the serve and the receive."""

    kind = "bot"

    def __init__(self, pool: SkillPool = DEFAULT_POOL, seed: int = 0) -> None:
        idx = pool.index
        self.rng = np.random.default_rng(seed)
        self.fp = {k: idx(0, k) for k in ("goto_middle", "pass_left", "pass_right", "hover")}
        self.sp = {k: idx(1, k) for k in ("goto", "set", "hover")}
        self.att = {k: idx(2, k) for k in ("goto", "attack_left", "attack_right", "hover")}
        self.attacks = np.zeros(0, dtype=np.int64)  # per seat: attacks chosen, from a random 0 or 1 (the side's parity)
        self.attacking = np.zeros(0, dtype=bool)  # the seat's current choice is an attack

    def _grow(self, seats: np.ndarray) -> None:
        need = int(seats.max()) + 1 if seats.size else 0
        if need > self.attacks.size:  # a new seat's first attack goes left (count 0) or right (1) at random
            self.attacks = np.concatenate([self.attacks, self.rng.integers(0, 2, size=need - self.attacks.size)])
            self.attacking = np.concatenate([self.attacking, np.zeros(need - self.attacking.size, dtype=bool)])

    def choose(self, obs, seats):
        seats = np.asarray(seats, dtype=np.int64)
        self._grow(seats)
        n = len(obs)
        # the serve is not a first touch: until the ball crosses, the serving team just waits
        touched = (obs[:, HL_OWN_TOUCHED] > 0.5) & (obs[:, HL_IN_SERVE] < 0.5)[:, None]  # (N, 3)
        ball, vel = obs[:, HL_BALL_POS], obs[:, HL_BALL_VEL]
        down, _ = predicted_crossing(ball, vel, PASS_HEIGHT)
        coming = (obs[:, HL_OWN_HALF] > 0.5) | (down[:, 0] > 0.0)
        fp = np.where(coming, np.where(down[:, 1] > 0.0, self.fp["pass_left"], self.fp["pass_right"]),
                      self.fp["goto_middle"])
        sp = np.full(n, self.sp["goto"])
        att = np.full(n, self.att["goto"])
        after_fp = touched[:, 0] & ~touched[:, 1] & ~touched[:, 2]
        after_sp = touched[:, 1] & ~touched[:, 2]
        after_att = touched[:, 2]
        fp = np.where(touched.any(axis=1), self.fp["hover"], fp)
        sp = np.where(after_fp, self.sp["set"], np.where(after_sp | after_att, self.sp["hover"], sp))
        new_attack = after_sp & ~self.attacking[seats]
        self.attacks[seats[new_attack]] += 1
        side = (self.attacks[seats] - 1) % 2
        att = np.where(after_sp, np.where(side == 0, self.att["attack_left"], self.att["attack_right"]), att)
        att = np.where(after_att, self.att["hover"], att)
        self.attacking[seats] = after_sp
        return np.stack([fp, sp, att], -1)

    def new_points(self, seats):
        seats = np.asarray(seats, dtype=np.int64)
        self._grow(seats)
        self.attacking[seats] = False


class PaperBot(HighLevel):
    """The paper's rule-based baseline: one exchange per point, then hover.

    Per seat, a turn that only moves forward within a point. A team that serves serves (the serve
    override), aiming at an anchor drawn per point in SERVE_BOX, and its three drones hover for the
    rest of the point. A team that receives waits at its posts while the serve override plays the
    receive; then SecPass sets, Att attacks toward a side drawn once per point (seeded), and once
    the attack is hit, or the ball has left the team's half after a touch of its own, all three
    hover for the rest of the point, whatever comes back. `Bot` plays every possession of a rally
    instead."""

    kind = "paper_bot"
    SERVE_BOX = ((-6.0, -2.0), (-4.2, 2.0))  # team frame (the other half is x < 0): x in [-6, -4.2], y in [-2, 2]
    NEW, SERVING, RECEIVING, OVER = range(4)  # a seat's turn within its point

    def __init__(self, pool: SkillPool = DEFAULT_POOL, seed: int = 0) -> None:
        idx = pool.index
        self.rng = np.random.default_rng(seed)
        self.hover = np.array([idx(0, "hover"), idx(1, "hover"), idx(2, "hover")])
        self.posts = np.array([idx(0, "goto_middle"), idx(1, "goto"), idx(2, "goto")])
        self.set = idx(1, "set")
        self.attacks = np.array([idx(2, "attack_left"), idx(2, "attack_right")])
        self.turn = np.zeros(0, dtype=np.int64)
        self.touched = np.zeros(0, dtype=bool)  # the seat's team has touched the ball this point
        self.side = np.zeros(0, dtype=np.int64)  # this point's attack side
        self.anchor = np.zeros((0, 2))  # this point's serve anchor

    def _grow(self, seats: np.ndarray) -> None:
        need = int(seats.max()) + 1 if seats.size else 0
        if need > self.turn.size:
            more = need - self.turn.size
            self.turn = np.concatenate([self.turn, np.full(more, self.NEW)])
            self.touched = np.concatenate([self.touched, np.zeros(more, dtype=bool)])
            self.side = np.concatenate([self.side, self.rng.integers(0, 2, size=more)])
            self.anchor = np.concatenate([self.anchor, self.rng.uniform(*self.SERVE_BOX, size=(more, 2))])

    def choose(self, obs, seats):
        seats = np.asarray(seats, dtype=np.int64)
        self._grow(seats)
        turn = self.turn[seats]
        own_half = obs[:, HL_OWN_HALF] > 0.5
        # a point starts with the ball at the server: in its own half
        turn = np.where(turn == self.NEW, np.where(own_half, self.SERVING, self.RECEIVING), turn)
        touched = (obs[:, HL_OWN_TOUCHED] > 0.5) & (obs[:, HL_IN_SERVE] < 0.5)[:, None]  # (N, 3)
        played = self.touched[seats] | touched.any(axis=1)
        over = (turn == self.RECEIVING) & (touched[:, 2] | (played & ~own_half))
        turn = np.where(over, self.OVER, turn)
        self.turn[seats], self.touched[seats] = turn, played
        choice = np.broadcast_to(self.posts, (len(obs), TEAM)).copy()
        choice[:, 0] = np.where(touched.any(axis=1), self.hover[0], choice[:, 0])
        choice[:, 1] = np.where(touched[:, 0], self.set, choice[:, 1])
        choice[:, 1] = np.where(touched[:, 1] | touched[:, 2], self.hover[1], choice[:, 1])
        choice[:, 2] = np.where(touched[:, 1], self.attacks[self.side[seats]], choice[:, 2])
        return np.where((turn == self.RECEIVING)[:, None], choice, self.hover)

    def new_points(self, seats):
        seats = np.asarray(seats, dtype=np.int64)
        self._grow(seats)
        self.turn[seats], self.touched[seats] = self.NEW, False
        self.side[seats] = self.rng.integers(0, 2, size=seats.size)
        self.anchor[seats] = self.rng.uniform(*self.SERVE_BOX, size=(seats.size, 2))

    def serve_anchor(self, seats):
        seats = np.asarray(seats, dtype=np.int64)
        self._grow(seats)
        return self.anchor[seats]


class LearnedHighLevel(HighLevel):
    """A `HighLevelPolicy` checkpoint, sampling its heads (seeded)."""

    kind = "high_level"

    def __init__(self, policy: highlevel.HighLevelPolicy, seed: int = 0, deterministic: bool = False) -> None:
        self.policy = policy
        self.deterministic = deterministic
        self.generator = torch.Generator().manual_seed(seed)

    def choose(self, obs, seats):
        return self.policy.choose(obs, self.deterministic, self.generator)


class LearningHighLevel(HighLevel):
    """The learner's side in Stage II: samples its heads and opens a transition per decision
    (`workers.mappo.PendingTransitions`, one seat per game). With `record` off, decisions are
    made but not recorded (the collector then records every control step)."""

    kind = "learner"

    def __init__(self, policy: highlevel.HighLevelPolicy, pending, seed: int = 0, record: bool = True) -> None:
        self.policy, self.pending, self.record = policy, pending, record
        self.generator = torch.Generator().manual_seed(seed)

    def choose(self, obs, seats):
        actions, logp, values = self.policy.act(obs, self.generator)
        if self.record:
            self.pending.decide(np.asarray(seats) // 2, obs, actions, logp, values)
        return actions




def is_high_level(spec: Mapping[str, Any]) -> bool:
    return spec.get("kind") in HIGH_LEVEL_KINDS


def high_level_from_spec(spec: Mapping[str, Any], pool: SkillPool = DEFAULT_POOL, seed: int = 0) -> HighLevel:
    """The high level a spec names, to play in `pool` (which holds its own pool: a high level built
    for a smaller pool plays its options, which keep their indices in a grown one; one whose pool
    grew apart from it, its "refined" not a prefix of the pool's, has its picks mapped, `remap`).
    A spec's "skills" ({pool key: skill checkpoint}) are networks its drones run instead of the pool's."""
    kind = spec.get("kind")
    own, remap = pool, None
    if is_high_level(spec) and spec.get("refined") and kind not in ("bot", "paper_bot"):
        own = grown_pool([(r["skill"], r["key"]) for r in spec["refined"]])
        remap = _remap(own, pool)
        pool = own
    if kind == "bot":
        player: HighLevel = Bot(DEFAULT_POOL, seed=seed)
    elif kind == "paper_bot":
        player = PaperBot(DEFAULT_POOL, seed=seed)
    elif kind == "random":
        player = RandomHighLevel(pool_of([spec])[0], seed=seed)
    elif kind == "high_level":
        policy, _ = highlevel.load(spec["path"])
        if not pool.fits(policy.head_sizes):
            raise UserError(f"{spec['path']}: built for heads {list(policy.head_sizes)}, which the skill pool "
                            f"{list(pool.head_sizes)} does not hold")
        player = LearnedHighLevel(policy, seed=seed)
    else:
        raise UserError(f"unknown high-level kind {kind!r}; known: {list(HIGH_LEVEL_KINDS)}")
    if spec.get("skills"):
        player.skills = frozen_overrides(spec["skills"], pool)
    player.remap = remap
    return player


def _remap(own: SkillPool, played: SkillPool) -> tuple[np.ndarray, ...] | None:
    """Per head, the index in `played` of each option of `own` (None where `own` is a prefix)."""
    maps = tuple(np.array([played.index(role, o.name) for o in head], dtype=np.int64)
                 for role, head in enumerate(own.heads))
    return None if all((m == np.arange(m.size)).all() for m in maps) else maps


def frozen_overrides(paths: Mapping[str, str], pool: SkillPool) -> dict[str, SkillOverride]:
    """Networks ({pool key: skill checkpoint}) a side's drones run, frozen, instead of the pool's."""
    return {key: _frozen_override(key, path, pool) for key, path in paths.items()}


def _frozen_override(key: str, path: str, pool: SkillPool) -> SkillOverride:
    from workers import checkpoint

    policy, _, _ = checkpoint.load(path, skill=pool.base_skill(key))
    frozen = policy.frozen()
    return lambda obs, *_: frozen(obs)


def pool_of(specs: list[Mapping[str, Any]]) -> tuple[SkillPool, dict[str, str]]:
    """The skill pool in which every high-level side of `specs` plays, and the checkpoint of each
    refined network in it. A side's "refined" lists the networks its pool grew by ({"skill", "key",
    "path"}, in joining order). The pool played holds every side's: the first side's networks, then
    each later side's not held yet, in its order. Where the pools are one grown from the other, that
    is the largest, and every side's options keep their indices; a side whose pool grew apart from
    the first's plays its own options through `high_level_from_spec`'s index map."""
    union: dict[str, Mapping[str, str]] = {}
    for spec in specs:
        for r in (spec.get("refined", ()) if is_high_level(spec) else ()):
            union.setdefault(r["key"], r)
    return grown_pool([(r["skill"], k) for k, r in union.items()]), {k: r["path"] for k, r in union.items()}


def load_pool_skills(pool: SkillPool = DEFAULT_POOL, paths: Mapping[str, str] | None = None
                     ) -> tuple[dict[str, Policy], list[dict[str, str]]]:
    """The frozen networks a pool plays (the shipped skills, and refined ones from `paths`, by
    key), and their identities (skill, sha256)."""
    from workers import checkpoint

    refined = {key for _, key in pool.refined()}
    skills, identities = load_skills([k for k in pool.skills() if k not in refined], SkillTrainConfig())
    for key, skill in ((k, s) for s, k in pool.refined()):
        if key not in (paths or {}):
            raise UserError(f"the skill pool's refined network {key!r} has no checkpoint path")
        policy, manifest, _ = checkpoint.load(paths[key], skill=skill)
        skills[key] = policy.frozen()
        identities.append({"skill": skill, "key": key, "sha256": checkpoint.file_sha256(paths[key]),
                           "weights_sha256": manifest["weights_sha256"]})
    return skills, identities
