"""The high level's action table (docs/observations.md) and what each option asks of a skill.

A team's high-level action is one choice per role head: FirstPass, SecPass, Att. Each choice is an
`Option`: the skill the role's drone then runs at 50 Hz and that skill's parameters (a goto or
hover target, a pass or attack side). A `SkillPool` is one version of the table: Stage III adds
options to a head when a refined skill joins the pool, so head sizes come from the pool.

Sides are those the skills were trained with: index 0 is "left", 1 "right", as the attacker sees
them (Attack spikes to (-5, -2) for left, (-5, 2) for right in its own frame). Pass is told the side
the other team's attack was aimed at, so "pass left" is the option for a ball coming down on the
passer's +y side (the other team's left is our right, mirrored through the net).

The serve override: from a point's start until the receiving team's first touch, the server runs
Serve then, after its hit, Serve-hover, and the receiver goto to its ready position then, from the
serve's hit, Receive, whatever their heads chose.

Skill observations in the live game are built here from the team views, through the same
functions the training tasks use (`sim.observations.ball_skill_obs` and `position_obs`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.errors import UserError
from sim.observations import TeamView, ball_skill_obs, position_obs
from sim.spec import ROLES

BALL_SKILLS = ("serve", "receive", "pass", "set", "attack")
SIDED = ("pass", "attack")  # skills that observe a side one-hot
SERVE_ANCHOR = (-5.0, 0.0)  # the centre of Serve's anchor box: where the live serve aims
RECEIVER_READY = (4.0, 0.0, 1.0)  # the receiver's goto target during the serve (docs/observations.md)
SERVE_POST = (4.5, 0.0, 2.0)  # Serve-hover's post
LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class Option:
    """One choice of a role head: run `skill`, at `target` (position skills) or toward `side`.
    `policy` names the network that plays it when that is not the shipped `skill` (a refined skill
    of a grown pool, `SkillPool.grow`); the skill still decides the observation layout."""

    name: str
    skill: str
    target: tuple[float, float, float] | None = None
    side: int | None = None
    policy: str | None = None

    @property
    def key(self) -> str:
        """The name of the network this option runs (the skill's, unless refined)."""
        return self.policy or self.skill

    def __post_init__(self) -> None:
        if self.skill in SIDED and self.side not in (LEFT, RIGHT):
            raise UserError(f"option {self.name!r}: {self.skill} needs a side, {LEFT} (left) or {RIGHT} (right)")
        if self.skill not in BALL_SKILLS and self.target is None:
            raise UserError(f"option {self.name!r}: the position skill {self.skill} needs a target")


FIRST_PASS = (
    Option("goto_left", "goto", (4.5, -1.5, 1.0)),
    Option("goto_middle", "goto", (4.5, 0.0, 1.5)),
    Option("goto_right", "goto", (4.5, 1.5, 1.0)),
    Option("pass_left", "pass", side=LEFT),
    Option("pass_right", "pass", side=RIGHT),
    Option("hover", "pass_hover", (4.5, 0.0, 1.5)),
)
SEC_PASS = (
    Option("goto", "goto", (2.0, -2.0, 1.8)),
    Option("set", "set"),
    Option("hover", "set_hover", (2.0, -2.0, 1.0)),
)
ATT = (
    Option("goto", "goto", (2.0, 1.5, 2.5)),
    Option("attack_left", "attack", side=LEFT),
    Option("attack_right", "attack", side=RIGHT),
    Option("hover", "attack_hover", (2.0, 0.0, 2.5)),
)
OVERRIDE_SKILLS = ("serve", "serve_hover", "goto", "receive")


@dataclass(frozen=True)
class SkillPool:
    """The options of each role head (FirstPass, SecPass, Att): one version of the skill pool."""

    heads: tuple[tuple[Option, ...], ...] = (FIRST_PASS, SEC_PASS, ATT)

    def __post_init__(self) -> None:
        if len(self.heads) != len(ROLES) or not all(self.heads):
            raise UserError(f"a skill pool has one non-empty head per role {ROLES}; got {len(self.heads)} heads")

    @property
    def head_sizes(self) -> tuple[int, ...]:
        return tuple(len(h) for h in self.heads)

    def skills(self) -> tuple[str, ...]:
        """Every network (option key) the pool's options and the serve override run, each once, in
        a fixed order: the shipped skills first, then refined ones in the order they joined."""
        shipped = [o.skill for head in self.heads for o in head if o.policy is None]
        return tuple(dict.fromkeys([*OVERRIDE_SKILLS, *shipped, *(key for _, key in self.refined())]))

    def base_skill(self, key: str) -> str:
        """The skill (observation layout) of the network `key`."""
        if key in OVERRIDE_SKILLS:
            return key
        for head in self.heads:
            for option in head:
                if option.key == key:
                    return option.skill
        raise UserError(f"the skill pool runs no network {key!r}; it runs {list(self.skills())}")

    def grow(self, skill: str, key: str) -> SkillPool:
        """The pool with a refined `skill` (network `key`) added to the head that plays `skill`: one
        new option per option of that skill there, with the same target and side, appended, so the
        options of the smaller pool keep their indices (its high levels still play in this one)."""
        if skill not in REFINABLE:
            raise UserError(f"skill {skill!r} cannot be refined into a new option; refinable: {list(REFINABLE)}")
        if key in self.skills():
            raise UserError(f"the skill pool already runs a network named {key!r}")
        heads = [list(head) for head in self.heads]
        role = next(r for r, head in enumerate(self.heads) if any(o.skill == skill for o in head))
        base = [o for o in self.heads[role] if o.skill == skill and o.policy is None]
        heads[role] += [Option(f"{o.name}@{key}", skill, o.target, o.side, policy=key) for o in base]
        return SkillPool(tuple(tuple(h) for h in heads))

    def refined(self) -> tuple[tuple[str, str], ...]:
        """(skill, key) of every refined network, in the order they joined."""
        return tuple(dict.fromkeys((o.skill, o.policy) for head in self.heads for o in head if o.policy))

    def fits(self, head_sizes: tuple[int, ...] | list[int]) -> bool:
        """A high level with these head sizes can play in this pool (its options are a prefix)."""
        return len(head_sizes) == len(self.heads) and all(0 < n <= len(h) for n, h in zip(head_sizes, self.heads,
                                                                                            strict=True))

    def index(self, role: int, name: str) -> int:
        """The head index of the option called `name` in role `role`'s head."""
        for i, option in enumerate(self.heads[role]):
            if option.name == name:
                return i
        raise UserError(f"{ROLES[role]} has no option {name!r}; it has {[o.name for o in self.heads[role]]}")

    def describe(self) -> list[list[dict]]:
        return [[{"name": o.name, "skill": o.skill, "target": o.target, "side": o.side,
                  **({"policy": o.policy} if o.policy else {})} for o in head]
                for head in self.heads]


DEFAULT_POOL = SkillPool()
# Skills whose options live in one role's head only (not the serve override's): Stage III refines these
REFINABLE = ("pass", "pass_hover", "set", "set_hover", "attack", "attack_hover")
# The serve override's skills: Stage III refines these too, and a kept one replaces the team's
# network (its drones run it instead of the shipped one) rather than joining a head
REPLACEABLE = ("serve", "receive")
STAGE3_SKILLS = (*REFINABLE, *REPLACEABLE)


def grown_pool(refined: list[tuple[str, str]] | tuple[tuple[str, str], ...]) -> SkillPool:
    """The shipped pool grown by refined networks, (skill, key) in the order they joined."""
    pool = DEFAULT_POOL
    for skill, key in refined:
        pool = pool.grow(skill, key)
    return pool


def skill_obs(skill: str, view: TeamView, rows: np.ndarray, team: np.ndarray, slot: np.ndarray,
              target: np.ndarray | None = None, side: np.ndarray | None = None) -> np.ndarray:
    """(N, d) the observation `skill` is trained on, of drone `slot` (team order) of `team` in
    games `rows`, in that team's frame. `target` (N, 3) for position skills and Serve (its anchor at
    height 0), `side` (N,) for Pass and Attack. May-hit is "this drone has not touched the ball in
    this possession", as a training task's "not yet hit"."""
    state = view.drones[rows, team, slot]
    if skill not in BALL_SKILLS:
        return position_obs(state, target)
    ball, vel = view.ball_pos[rows, team], view.ball_vel[rows, team]
    extra = None
    if skill in SIDED:
        extra = np.eye(2)[side]
    elif skill == "serve":  # toward the anchor in `target` (x, y, 0), else the live game's SERVE_ANCHOR
        extra = ball - (np.array([*SERVE_ANCHOR, 0.0]) if target is None else target)
    return ball_skill_obs(state, ball, vel, ~view.touched[rows, team, slot], extra)
