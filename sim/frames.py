"""Rotations and the team frames: the one place where the far team's mirroring happens.

Team 0 owns x > 0 and sees the world as it is. Team 1's canonical frame is the world rotated
180 degrees about z (x and y negated, yaw + pi), so both teams see "my half is x > 0".
"""

from __future__ import annotations

import numpy as np

# (2, 3): per team, the sign applied to (x, y, z) of a position, a velocity or a world vector.
TEAM_SIGN = np.array([[1.0, 1.0, 1.0], [-1.0, -1.0, 1.0]])


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4) in wxyz order."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def euler_to_quat(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) wxyz from roll, pitch, yaw (z-y-x intrinsic)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy],
        -1,
    )


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """The same rotations with w >= 0."""
    return np.where(q[..., :1] < 0, -q, q)


def mirror_quat(q: np.ndarray) -> np.ndarray:
    """A yaw of pi composed with q (wxyz): (w, x, y, z) -> (-z, -y, x, w), then w >= 0."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return canonical_quat(np.stack([-z, -y, x, w], -1))


def to_team_frame(vectors: np.ndarray, team: int) -> np.ndarray:
    """Positions, velocities or world-frame vectors (..., 3) as `team` sees them."""
    return vectors * TEAM_SIGN[team] if team else vectors


def quat_to_team_frame(q: np.ndarray, team: int) -> np.ndarray:
    return mirror_quat(q) if team else canonical_quat(q)


def team_order(team: int, n_drones: int = 6) -> np.ndarray:
    """Drone indices as `team` lists them: its own three first, then the opponents'."""
    half = n_drones // 2
    own = np.arange(half) + team * half
    other = np.arange(half) + (1 - team) * half
    return np.concatenate([own, other])
