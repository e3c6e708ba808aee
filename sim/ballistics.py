"""Ballistics and racket bounces: pure functions of ball states (no world, no task).

The ball flies without drag (docs/numbers.md), so its path after a hit is known in closed form;
the tasks' after-hit rewards, the racket plans and the Bot's reading of a ball all use these.
"""

from __future__ import annotations

import numpy as np

GRAVITY = 9.81
RESTITUTION = 0.8  # ball-racket, as calibrated (docs/numbers.md; `hcsp sim calibrate`)


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-6)


def predicted_landing(pos: np.ndarray, vel: np.ndarray, radius: float) -> np.ndarray:
    """Where a ballistic ball (..., 3) at pos with vel first comes down to z = radius: (..., 2)."""
    return predicted_crossing(pos, vel, radius)[0]


def predicted_crossing(pos: np.ndarray, vel: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Where a ballistic ball comes down through `height`: xy (..., 2), and whether it reaches it
    at all (..., bool). A ball whose apex stays below `height` is placed at its apex."""
    vz = vel[..., 2]
    disc = vz**2 + 2.0 * GRAVITY * (pos[..., 2] - height)
    reaches = disc >= 0.0
    t = np.where(reaches, (vz + np.sqrt(np.maximum(disc, 0.0))) / GRAVITY, np.maximum(vz, 0.0) / GRAVITY)
    return pos[..., :2] + vel[..., :2] * t[..., None], reaches


def descent_velocity(pos: np.ndarray, vel: np.ndarray, height: np.ndarray) -> np.ndarray:
    """(N, 3) the velocity with which a ballistic ball at pos (N, 3) with vel comes down through
    `height` (N,) (zero vertical speed where it never reaches it)."""
    vz = -np.sqrt(np.maximum(vel[:, 2:3] ** 2 + 2.0 * GRAVITY * (pos[:, 2:3] - height[:, None]), 0.0))
    return np.concatenate([vel[:, :2], vz], -1)


def racket_speed(v_in: np.ndarray, v_out: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The racket's speed along `normal` (N,) that turns `v_in` into `v_out` along it."""
    push = (np.einsum("bi,bi->b", v_out, normal) + RESTITUTION * np.einsum("bi,bi->b", v_in, normal))
    return push / (1.0 + RESTITUTION)
