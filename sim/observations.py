"""Observations of both teams, each in its own canonical frame (docs/observations.md).

Everything is built batched from one `TeamView` per control step. Layouts (each vector is the
concatenation, in this order):

Drone state, 23 (`DRONE_STATE`): position 3, quaternion wxyz with w >= 0 4, linear velocity 3,
    angular velocity 3 (team frame, not body frame), heading = body x axis 3, up = body z axis 3,
    rotor throttles in [-1, 1] 4 (throttle = sqrt(thrust fraction), mapped 2 t - 1).
High level, 100 (`high_level_obs`): for own FirstPass, SecPass, Att, then the opponents'
    FirstPass, SecPass, Att: position 3, quaternion 4, linear velocity 3, angular velocity 3
    (13 x 6 = 78); ball position 3; ball velocity 3; for the same six drones in the same order an
    already-touched one-hot [touched, not touched] (12); ball side one-hot [own half, other half]
    (2); phase one-hot [serve, rally] (2).
Ball skill, 34 (`ball_skill_obs`, Receive and Set): drone state 23; ball position 3; ball minus
    drone position 3; ball velocity 3; my-turn one-hot [may hit, may not] (2).
    36 (Pass, Attack): the 34, then a side one-hot [left, right] (2): the attack side for Attack,
    the opponent's attack side for Pass.
    37 (Serve): the 34, then ball minus serve target 3.
Hover and GoTo, 26 (`hover_obs`): target minus position 3; drone state without its position 20;
    target heading minus heading 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.frames import TEAM_SIGN, canonical_quat, mirror_quat, quat_to_mat, team_order

DRONE_STATE = 23
HIGH_LEVEL = 100
BALL_SKILL = 34
BALL_SKILL_SIDE = 36
SERVE = 37
HOVER = 26
# Where things sit in the 100-dim high-level observation (`high_level_obs`)
HL_BALL_POS, HL_BALL_VEL = slice(78, 81), slice(81, 84)
HL_OWN_TOUCHED = slice(84, 90, 2)  # the "touched" half of the pairs of own FirstPass, SecPass, Att
HL_OWN_HALF = 96  # 1 when the ball is in the team's half
HL_IN_SERVE = 98  # 1 during the serve phase


@dataclass
class TeamView:
    """The game as each team sees it; team axis 1 (0: team 0's frame, 1: team 1's)."""

    drones: np.ndarray  # (B, 2, n, 23): drones in team order (own three first)
    ball_pos: np.ndarray  # (B, 2, 3)
    ball_vel: np.ndarray  # (B, 2, 3)
    touched: np.ndarray  # (B, 2, n) bool, team order
    may_hit: np.ndarray  # (B, 2, n) bool, team order: this drone may legally touch the ball now
    own_half: np.ndarray  # (B, 2) bool: the ball is in the team's half
    in_serve: np.ndarray  # (B,) bool


def drone_states(qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray, n: int) -> np.ndarray:
    """World-frame 23-dim states (B, n, 23) from qpos (B, nq), qvel (B, nv), act (B, 4 n)."""
    batch = qpos.shape[0]
    q = qpos[:, : 7 * n].reshape(batch, n, 7)
    v = qvel[:, : 6 * n].reshape(batch, n, 6)
    quat = canonical_quat(q[..., 3:7])
    rot = quat_to_mat(quat)  # (B, n, 3, 3)
    omega_world = np.einsum("bnij,bnj->bni", rot, v[..., 3:6])
    throttle = 2.0 * np.sqrt(np.clip(act.reshape(batch, n, 4), 0.0, 1.0)) - 1.0
    return np.concatenate([q[..., :3], quat, v[..., :3], omega_world, rot[..., :, 0], rot[..., :, 2], throttle], -1)


def mirror_drone_states(states: np.ndarray) -> np.ndarray:
    """23-dim states (..., 23) as the other team sees them (180 degrees about z)."""
    sign = TEAM_SIGN[1]
    out = states.copy()
    for start in (0, 7, 10, 13, 16):  # position, linear and angular velocity, heading, up
        out[..., start : start + 3] *= sign
    out[..., 3:7] = mirror_quat(states[..., 3:7])
    return out


def build_view(qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray, turn: np.ndarray, touched: np.ndarray,
               ball_side: np.ndarray, in_serve: np.ndarray, n: int) -> TeamView:
    """The team views from the physics state and the referee's state (world indexing)."""
    world = drone_states(qpos, qvel, act, n)  # (B, n, 23)
    ball_pos, ball_vel = qpos[:, 7 * n : 7 * n + 3], qvel[:, 6 * n : 6 * n + 3]
    team_of = (np.arange(n) >= n // 2).astype(np.int64)
    may_hit = (team_of[None, :] == turn[:, None]) & ~touched  # (B, n) world order
    orders = [team_order(0, n), team_order(1, n)]
    drones = np.stack([world[:, orders[0]], mirror_drone_states(world[:, orders[1]])], axis=1)
    return TeamView(
        drones=drones,
        ball_pos=np.stack([ball_pos, ball_pos * TEAM_SIGN[1]], axis=1),
        ball_vel=np.stack([ball_vel, ball_vel * TEAM_SIGN[1]], axis=1),
        touched=np.stack([touched[:, orders[0]], touched[:, orders[1]]], axis=1),
        may_hit=np.stack([may_hit[:, orders[0]], may_hit[:, orders[1]]], axis=1),
        own_half=np.stack([ball_side == 0, ball_side == 1], axis=1),
        in_serve=in_serve.copy(),
    )


def _one_hot(flag: np.ndarray) -> np.ndarray:
    flag = flag.astype(np.float64)
    return np.stack([flag, 1.0 - flag], -1)


def high_level_obs(view: TeamView) -> np.ndarray:
    """(B, 2, 100): each team's high-level observation."""
    batch = view.drones.shape[0]
    bodies = view.drones[..., :13].reshape(batch, 2, -1)  # (B, 2, 78)
    serve = np.broadcast_to(view.in_serve[:, None], (batch, 2))
    return np.concatenate(
        [bodies, view.ball_pos, view.ball_vel, _one_hot(view.touched).reshape(batch, 2, -1),
         _one_hot(view.own_half), _one_hot(serve)],
        -1,
    )


def position_obs(state: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(N, 26) Hover / GoTo observation from 23-dim drone states (N, 23) and targets (N, 3), both in
    the team's frame; the target heading is the team's +x."""
    heading = state[:, 13:16]
    target_heading = np.broadcast_to([1.0, 0.0, 0.0], heading.shape)
    return np.concatenate([target - state[:, :3], state[:, 3:], target_heading - heading], -1)


def ball_skill_obs(state: np.ndarray, ball: np.ndarray, vel: np.ndarray, may_hit: np.ndarray,
                   extra: np.ndarray | None = None) -> np.ndarray:
    """(N, 34 + extra) ball-skill observation, all in the team's frame: drone state (N, 23), ball
    position, ball minus drone, ball velocity, may-hit one-hot (N,) bool, then `extra` (N, k): the
    side one-hot (k = 2) or ball minus serve target (k = 3). Every skill, in its training task and
    in the live game, is fed through this one function."""
    parts = [state, ball, ball - state[:, :3], vel, np.stack([may_hit, ~may_hit], -1).astype(float)]
    return np.concatenate(parts if extra is None else [*parts, extra], -1)
