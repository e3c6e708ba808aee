"""Stage I skill tasks, the world side: batched single-drone environments (docs/numbers.md, Skills).

Split by job: `base` (the task base: stepping, auto-reset, held drones, weighted rewards, states
recorded at a frozen skill's hit), `banks` (recorded ball banks), `position` (Hover, GoTo), `ball`
(the ball tasks' base, Serve), `rally` (Receive, Pass, Set, Attack); ballistics and racket bounces are pure functions in
`sim.ballistics`. A chained task starts its episodes from a bank of states recorded at the
moment the preceding frozen skill hit the ball (docs/numbers.md).
"""

from __future__ import annotations

from sim.ballistics import GRAVITY, RESTITUTION, predicted_crossing, predicted_landing
from sim.errors import UserError
from sim.tasks.ball import REPO, BallTask, Serve
from sim.tasks.banks import ball_rows, load_ball_bank
from sim.tasks.base import (
    ALL,
    PARK_BALL,
    UPRIGHT,
    Policy,
    SkillTask,
    TaskStep,
    Worlds,
    hover_reward,
    record_hit_bank,
)
from sim.tasks.position import ChainedHover, GoTo, HoverAfter, PositionTask, hover_task
from sim.tasks.rally import Attack, FirstTouch, Pass, Receive, SendBall, Set

# Hover posts (docs/numbers.md), one declaration each: the post and the skill whose hit it follows.
ServeHover = hover_task(HoverAfter("serve_hover", "serve", (4.5, 0.0, 2.0)), Serve)
ReceiveHover = hover_task(HoverAfter("receive_hover", "receive", (4.5, 0.0, 1.5)), Receive)
SetHover = hover_task(HoverAfter("set_hover", "set", (1.5, -2.0, 1.0)), Set)
AttackHover = hover_task(HoverAfter("attack_hover", "attack", (1.5, 0.0, 2.5)), Attack)
PassHover = hover_task(HoverAfter("pass_hover", "pass", (4.5, 0.0, 1.5)), Pass)

TASKS: dict[str, type[SkillTask]] = {
    t.name: t for t in (GoTo, Serve, ServeHover, Receive, ReceiveHover, Set, SetHover, Attack, AttackHover,
                        Pass, PassHover)
}


def task_class(name: str) -> type[SkillTask]:
    try:
        return TASKS[name]
    except KeyError:
        raise UserError(f"unknown skill {name!r}; known: {sorted(TASKS)}") from None


__all__ = [
    "ALL", "GRAVITY", "PARK_BALL", "REPO", "RESTITUTION", "TASKS", "UPRIGHT", "Attack", "AttackHover", "BallTask",
    "ChainedHover", "FirstTouch", "GoTo", "HoverAfter", "Pass", "PassHover", "Policy", "PositionTask", "Receive",
    "ReceiveHover", "SendBall", "Serve", "ServeHover", "Set", "SetHover", "SkillTask", "TaskStep", "Worlds",
    "ball_rows", "hover_reward", "hover_task", "load_ball_bank", "predicted_crossing", "predicted_landing",
    "record_hit_bank", "task_class",
]
