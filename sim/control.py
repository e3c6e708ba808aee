"""Classical controllers over the PRT interface, batched in numpy.

- `mixer`: collective thrust and body torques to per-rotor thrusts (the quadrotor X mixer).
- `PositionController`: a geometric position controller (for the demo, scenarios and the
  rule-based parts), which returns PRT actions.
- `RatePID`: the CTBR option of docs/observations.md (collective thrust and body rates, followed by a
  rate PID at 800 Hz).
"""

from __future__ import annotations

import numpy as np

from sim import spec as S
from sim.frames import quat_to_mat
from sim.spec import Drone


def allocation(drone: Drone) -> np.ndarray:
    """(4, 4) matrix A with [T, tau_x, tau_y, tau_z] = A @ rotor_thrusts."""
    xy = drone.rotor_xy
    spin = np.asarray(drone.rotor_spin, dtype=float)
    return np.stack([np.ones(4), xy[:, 1], -xy[:, 0], drone.moment_ratio * spin])


def mixer(wrench: np.ndarray, drone: Drone) -> np.ndarray:
    """Per-rotor thrust fractions (..., 4) in [0, 1] for wanted [T, tau_x, tau_y, tau_z] (..., 4)."""
    inv = np.linalg.inv(allocation(drone))
    thrust = wrench @ inv.T
    return np.clip(thrust / drone.max_rotor_thrust, 0.0, 1.0)


def fraction_to_prt(fraction: np.ndarray) -> np.ndarray:
    return 2.0 * fraction - 1.0


class PositionController:
    """Geometric (SE(3)) position controller: target positions to PRT actions, batched."""

    def __init__(self, drone: Drone | None = None, kp: float = 4.0, kd: float = 3.0,
                 att_freq: float = 12.0, att_damping: float = 0.9, max_tilt_acc: float = 6.0,
                 max_yaw_torque: float = 0.02) -> None:
        self.drone = drone or Drone()
        self.kp, self.kd, self.max_tilt_acc = kp, kd, max_tilt_acc
        self.max_yaw_torque = max_yaw_torque
        inertia = np.asarray(self.drone.inertia)
        self.k_rot = inertia * att_freq**2
        self.k_rate = inertia * 2.0 * att_damping * att_freq

    def __call__(self, pos: np.ndarray, quat: np.ndarray, vel: np.ndarray, omega: np.ndarray,
                 target: np.ndarray, yaw: float | np.ndarray = 0.0) -> np.ndarray:
        """PRT actions (..., 4) for drones at pos, quat (wxyz), world vel, body omega (..., 3)."""
        g = S.Court.gravity
        acc = self.kp * (target - pos) - self.kd * vel
        horizontal = np.linalg.norm(acc[..., :2], axis=-1, keepdims=True)
        acc[..., :2] *= np.minimum(1.0, self.max_tilt_acc / np.maximum(horizontal, 1e-9))
        acc[..., 2] += g
        rot = quat_to_mat(quat)
        b3 = acc / np.linalg.norm(acc, axis=-1, keepdims=True)
        yaw = np.broadcast_to(np.asarray(yaw, dtype=float), pos.shape[:-1])
        b1c = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1)
        b2 = np.cross(b3, b1c)
        b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
        b1 = np.cross(b2, b3)
        rot_des = np.stack([b1, b2, b3], -1)
        err = 0.5 * _vee(np.swapaxes(rot_des, -1, -2) @ rot - np.swapaxes(rot, -1, -2) @ rot_des)
        thrust = self.drone.mass * np.einsum("...i,...i->...", acc, rot[..., :, 2])
        torque = -self.k_rot * err - self.k_rate * omega
        # Yaw authority is small (k_m / k_f = 0.016 m): an unbounded yaw demand saturates the
        # rotors and costs roll and pitch control, so yaw gets what is left (docs/numbers.md).
        torque[..., 2] = np.clip(torque[..., 2], -self.max_yaw_torque, self.max_yaw_torque)
        wrench = np.concatenate([thrust[..., None], torque], -1)
        return fraction_to_prt(mixer(wrench, self.drone))


def _vee(m: np.ndarray) -> np.ndarray:
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], -1)


class RatePID:
    """CTBR: rates = a[0:3] x 144 deg/s, thrust = (a[3] + 1) / 2 of maximum, rate PID at 800 Hz.

    The gains (docs/numbers.md) are Crazyflie's rate-PID gains: errors in deg/s, outputs in PWM units of a
    16-bit motor command, mixed as an X quadrotor mixer (roll and pitch halved). We keep those
    units and divide by 65535 to get per-rotor thrust fractions.
    """

    PWM = 65535.0

    def __init__(self, shape: tuple[int, ...], drone: Drone | None = None) -> None:
        self.drone = drone or Drone()
        self.dt = 1.0 / S.CTBR_PID_HZ
        self.kp, self.ki, self.kd = (np.asarray(k) for k in (S.CTBR_KP, S.CTBR_KI, S.CTBR_KD))
        self.i_limit = np.asarray(S.CTBR_I_LIMIT)
        xy = self.drone.rotor_xy
        # (3, 4): how each rotor's command moves with the roll, pitch and yaw outputs
        self.mix = np.stack([np.sign(xy[:, 1]) * 0.5, -np.sign(xy[:, 0]) * 0.5,
                             np.asarray(self.drone.rotor_spin, dtype=float)])
        self.integral = np.zeros((*shape, 3))
        self.last_error = np.zeros((*shape, 3))

    def reset(self, mask: np.ndarray | None = None) -> None:
        index = slice(None) if mask is None else mask
        self.integral[index] = 0.0
        self.last_error[index] = 0.0

    def __call__(self, action: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Thrust fractions (..., 4) for CTBR actions (..., 4) and body rates omega (..., 3) rad/s."""
        rate_cmd = np.clip(action[..., :3], -1.0, 1.0) * S.CTBR_MAX_RATE_DEG
        error = rate_cmd - np.degrees(omega)
        self.integral = np.clip(self.integral + error * self.dt, -self.i_limit, self.i_limit)
        derivative = (error - self.last_error) / self.dt
        self.last_error = error
        output = self.kp * error + self.ki * self.integral + self.kd * derivative  # PWM units
        collective = (np.clip(action[..., 3:4], -1.0, 1.0) + 1.0) * 0.5
        return np.clip(collective + (output @ self.mix) / self.PWM, 0.0, 1.0)
