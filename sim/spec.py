"""Every number of the task that the simulator needs, in one place (world, drone, action spaces).

Where each comes from (the paper, its reference code, or a measurement here) is in
docs/numbers.md. Other modules refer to these; nothing else hard-codes a court size, a mass or a rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

N_DRONES = 6
DRONES_PER_TEAM = 3
ROTORS = 4
ROLES = ("FirstPass", "SecPass", "Att")


@dataclass(frozen=True)
class Court:
    half_length: float = 6.0  # x in [-6, 6]
    half_width: float = 3.0  # y in [-3, 3]
    net_height: float = 2.43
    net_half_thickness: float = 0.02  # the net collider is a thin box at x = 0
    gravity: float = 9.81


@dataclass(frozen=True)
class Ball:
    radius: float = 0.1
    mass: float = 0.005
    # Ball air drag is off by default, as in the paper's simulator; a real 5 g ball of this size
    # would have a terminal velocity near 2.4 m/s (docs/numbers.md). Linear drag, N s/m.
    drag: float = 0.0


@dataclass(frozen=True)
class Drone:
    """The Iris quadrotor as the reference code has it (docs/numbers.md)."""

    mass: float = 1.52
    # Izz is lowered from 0.0977 to Ixx + Iyy (rounded down): MuJoCo refuses inertias that break
    # the triangle inequality A + B >= C. Yaw is then ~18% more responsive than in the reference.
    inertia: tuple[float, float, float] = (0.0347563, 0.0458929, 0.0806)
    # Rotor positions (x, y) in the body frame, as RotorS's Iris has them: arms of 0.2555 and
    # 0.2385 m. Their moments cancel, so equal thrusts on the four rotors hover.
    rotor_pos: tuple[tuple[float, float], ...] = ((0.13, -0.22), (-0.13, 0.20), (0.13, 0.22), (-0.13, -0.20))
    rotor_spin: tuple[int, ...] = (1, 1, -1, -1)
    k_f: float = 8.54858e-6  # N / (rad/s)^2
    k_m: float = 1.3677729e-7  # N m / (rad/s)^2
    max_rotor_speed: float = 838.0  # rad/s
    # First-order motor lag as a time constant (not a per-step factor): the reference's factor
    # 0.43 per 20 ms step is tau = -0.02 / ln(1 - 0.43) = 35.6 ms.
    motor_tau: float = 0.0356
    # Collider of the frame (arms and body), half extents; the racket sits on top of it.
    frame_half: tuple[float, float, float] = (0.13, 0.18, 0.03)
    racket_radius: float = 0.2
    racket_half_height: float = 0.02  # a 4 cm disc: a 1 cm disc lets fast balls sink in
    racket_gap: float = 0.005  # between the frame top and the racket bottom
    # Aerodynamic drag, linear in velocity: damping of the free joint, so MuJoCo integrates it
    # implicitly on every substep. One value for the six dofs: N s/m on the linear ones and
    # N m s/rad on the angular ones (MJCF joint damping is one number per joint).
    drag: float = 0.05
    # Downwash: a drone inside the cylinder of radius `downwash_radius` below another drone is
    # pushed down by `downwash_coef` x the upper drone's thrust, fading linearly to zero over
    # `downwash_range` metres of height difference. Held over one control step (an applied force).
    downwash_coef: float = 0.1
    downwash_radius: float = 0.4
    downwash_range: float = 2.0

    @property
    def max_rotor_thrust(self) -> float:
        return self.k_f * self.max_rotor_speed**2  # 6.003 N

    @property
    def moment_ratio(self) -> float:
        return self.k_m / self.k_f  # 0.016 m

    @property
    def rotor_xy(self) -> np.ndarray:
        """(4, 2) rotor positions in the body frame."""
        return np.array(self.rotor_pos)

    @property
    def hover_action(self) -> float:
        """The PRT action (the same on all four rotors) whose thrust equals the weight: +0.242."""
        thrust_fraction = self.mass * Court.gravity / (ROTORS * self.max_rotor_thrust)
        return 2.0 * thrust_fraction - 1.0

    @property
    def racket_z(self) -> float:
        """Height of the racket centre above the body origin."""
        return self.frame_half[2] + self.racket_gap + self.racket_half_height


HOVER_ACTION = round(Drone().hover_action, 3)  # +0.242: the PRT action that holds a drone in the air


@dataclass(frozen=True)
class Contact:
    """Contact parameters, chosen by measurement (`hcsp sim calibrate`, docs/numbers.md).

    MuJoCo has no restitution: with the direct form solref = (-stiffness, -damping) the contact
    is a mass-independent damped spring, and its measured coefficient of restitution depends on
    the pair (stiffness, damping) and on the physics step.
    """

    # dt 0.002 s x 10 substeps: e = 0.80 (0.79 to 0.84 over contact phases) for 1 to 12 m/s;
    # 5, 6 or 8 substeps left some contact phases above 0.85 whatever the damping.
    ball_racket_solref: tuple[float, float] = (-30000.0, -25.0)
    ball_ground_solref: tuple[float, float] = (-30000.0, -25.0)
    # The net absorbs most of the ball's speed (a slack net, not a wall).
    ball_net_solref: tuple[float, float] = (-30000.0, -120.0)
    solimp: tuple[float, float, float] = (0.99, 0.99, 0.001)


@dataclass(frozen=True)
class Physics:
    control_hz: float = 50.0
    dt: float = 0.002  # physics step (s); chosen by `hcsp sim calibrate`, see Contact
    substeps: int = 10  # physics steps per 50 Hz control step
    episode_s: float = 15.0

    def __post_init__(self) -> None:
        if not math.isclose(self.dt * self.substeps * self.control_hz, 1.0, rel_tol=1e-9):
            raise ValueError(
                f"dt * substeps must equal one control step 1/{self.control_hz} s; "
                f"got dt={self.dt} x substeps={self.substeps}"
            )

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz

    @property
    def episode_steps(self) -> int:
        return round(self.episode_s * self.control_hz)


@dataclass(frozen=True)
class WorldSpec:
    court: Court = field(default_factory=Court)
    ball: Ball = field(default_factory=Ball)
    drone: Drone = field(default_factory=Drone)
    contact: Contact = field(default_factory=Contact)
    physics: Physics = field(default_factory=Physics)
    # The team of each drone, in body order. The game has (0, 0, 0, 1, 1, 1); a Stage I skill
    # world has only the drones its task needs, e.g. (0,) for Serve.
    teams: tuple[int, ...] = (0, 0, 0, 1, 1, 1)

    @property
    def n_drones(self) -> int:
        return len(self.teams)


# CTBR (collective thrust and body rates) followed by a rate PID at 800 Hz (docs/numbers.md).
CTBR_MAX_RATE_DEG = 144.0
CTBR_PID_HZ = 800.0
CTBR_KP = (250.0, 250.0, 120.0)
CTBR_KI = (500.0, 500.0, 16.7)
CTBR_KD = (2.5, 2.5, 0.0)
CTBR_I_LIMIT = (33.3, 33.3, 166.7)
