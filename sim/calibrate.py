"""Measurements of the world that the contact and physics-step choices rest on.

`hcsp sim calibrate` prints them; the tests assert them. A coefficient of restitution is
measured as the ratio of relative normal velocities just after and just before a contact
(the state before the first contacting substep, and the state after the last), over several
impact speeds and, at each speed, several contact phases (where inside a physics step the
contact begins), because a discrete contact spring gives a slightly different bounce at each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.batch import BatchSim
from sim.spec import WorldSpec

PARK_X = 3.0
PARK_Z = 2.0
BALL_Q = slice(42, 49)  # ball qpos in the 6-drone world
BALL_V = slice(36, 42)


def parked_rows(sim: BatchSim) -> np.ndarray:
    """States (B, nstate): drones level and still at hover thrust, three per side at PARK_Z; the
    ball at rest high above the court (callers move it)."""
    n = sim.spec.n_drones
    qpos = np.zeros((sim.batch, sim.model.nq))
    for i in range(n):
        side = 1.0 if i < n // 2 else -1.0
        qpos[:, 7 * i : 7 * i + 3] = [side * PARK_X, -2.0 + 2.0 * (i % 3), PARK_Z]
        qpos[:, 7 * i + 3] = 1.0
    qpos[:, 7 * n : 7 * n + 3] = [0.0, 0.0, 8.0]
    qpos[:, 7 * n + 3] = 1.0
    act = np.full((sim.batch, sim.model.nu), (sim.spec.drone.hover_action + 1.0) / 2.0)
    return sim.make_states(qpos, act=act)


def hover_actions(sim: BatchSim) -> np.ndarray:
    return np.full((sim.batch, sim.spec.n_drones, 4), sim.spec.drone.hover_action)


@dataclass
class Bounce:
    speed: float
    e_mean: float
    e_min: float
    e_max: float
    max_penetration_m: float  # how far the ball centre travelled past first touch
    contacts: int  # worlds (of the phases) in which a contact was seen

    def as_dict(self) -> dict:
        return {k: round(v, 4) if isinstance(v, float) else v for k, v in self.__dict__.items()}


def _run(sim: BatchSim, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """States (B, T, nstate) and sensors (B, T, nsensor) over `steps` control steps at hover."""
    actions = hover_actions(sim)
    states, sensors = [], []
    for _ in range(steps):
        out = sim.step(actions)
        states.append(out.states.copy())
        sensors.append(out.sensors.copy())
    return np.concatenate(states, axis=1), np.concatenate(sensors, axis=1)


def measure_bounce(
    target: str, speeds: tuple[float, ...] = (1.0, 3.0, 6.0, 9.0, 12.0), phases: int = 8,
    spec: WorldSpec | None = None,
) -> list[Bounce]:
    """Drops the ball straight down at each speed onto drone 0's racket (`racket`) or the ground
    (`ground`), once per contact phase, and measures the coefficient of restitution."""
    if target not in ("racket", "ground"):
        raise ValueError(f"target must be 'racket' or 'ground', got {target!r}")
    spec = spec or WorldSpec()
    speed = np.repeat(np.asarray(speeds, dtype=float), phases)  # (B,)
    phase = np.tile(np.arange(phases) / phases, len(speeds))
    sim = BatchSim(len(speed), spec, nthread=2)
    rows = parked_rows(sim)
    qpos, qvel = sim.qpos(rows), sim.qvel(rows)
    dt = spec.physics.dt
    if target == "racket":
        d = spec.drone
        touch_z = PARK_Z + d.racket_z + d.racket_half_height + spec.ball.radius
        xy, column, sensor = qpos[:, 0:2], 2, sim.layout.ball_racket.start
    else:
        touch_z = spec.ball.radius
        xy, column, sensor = np.tile([PARK_X + 2.0, 1.0], (sim.batch, 1)), None, sim.layout.ball_ground
    qpos[:, BALL_Q.start : BALL_Q.start + 2] = xy
    qpos[:, BALL_Q.start + 2] = touch_z + 0.001 + phase * speed * dt
    qvel[:, BALL_V.start + 2] = -speed
    sim.set_states(slice(None), rows)
    states, sensors = _run(sim, steps=8)
    ball_vz = sim.qvel(states)[..., BALL_V.start + 2]  # (B, T)
    other_vz = sim.qvel(states)[..., column] if column is not None else np.zeros_like(ball_vz)
    ball_z = sim.qpos(states)[..., BALL_Q.start + 2]
    e = np.full(sim.batch, np.nan)
    for b in range(sim.batch):
        touching = np.flatnonzero(sensors[b, :, sensor])
        if touching.size == 0:
            continue
        # sensors[t] are read at the state before substep t: that state is the last free one.
        before, after = max(touching[0] - 1, 0), touching[-1]
        rel_before = ball_vz[b, before] - other_vz[b, before]
        rel_after = ball_vz[b, after] - other_vz[b, after]
        e[b] = -rel_after / rel_before
    sim.close()
    e = e.reshape(len(speeds), phases)
    pen = (touch_z - ball_z.min(axis=1)).reshape(len(speeds), phases)
    return [
        Bounce(float(s), float(np.nanmean(row)), float(np.nanmin(row)), float(np.nanmax(row)),
               float(p.max()), int(np.isfinite(row).sum()))
        for s, row, p in zip(speeds, e, pen, strict=True)
    ]


def tunnelling(speed: float = 15.0, spec: WorldSpec | None = None) -> dict[str, bool]:
    """Whether a ball at `speed` stays on its side of a racket (falling onto it) and of the net
    (flying at it): True means it bounced back, as it must."""
    spec = spec or WorldSpec()
    sim = BatchSim(2, spec, nthread=1)
    rows = parked_rows(sim)
    qpos, qvel = sim.qpos(rows), sim.qvel(rows)
    d = spec.drone
    racket_top = PARK_Z + d.racket_z + d.racket_half_height
    qpos[0, BALL_Q.start : BALL_Q.start + 3] = [PARK_X, -2.0, racket_top + spec.ball.radius + 0.05]
    qvel[0, BALL_V.start + 2] = -speed
    qpos[1, BALL_Q.start : BALL_Q.start + 3] = [-0.5, 0.0, 1.2]
    qvel[1, BALL_V.start] = speed
    sim.set_states(slice(None), rows)
    states, _ = _run(sim, steps=10)
    ball = sim.qpos(states)[..., BALL_Q.start : BALL_Q.start + 3]  # (2, T, 3)
    sim.close()
    return {
        "racket": bool((ball[0, :, 2] > racket_top).all() and ball[0, -1, 2] > racket_top + 0.1),
        "net": bool((ball[1, :, 0] < 0.0).all()),
    }


def hover_error(seconds: float = 2.0, spec: WorldSpec | None = None) -> float:
    """Largest altitude change (m) of six drones holding the hover command (HOVER_ACTION) for `seconds`."""
    spec = spec or WorldSpec()
    sim = BatchSim(1, spec, nthread=1)
    sim.set_states(slice(None), parked_rows(sim))
    steps = round(seconds * spec.physics.control_hz)
    states, _ = _run(sim, steps)
    n = spec.n_drones
    z = sim.qpos(states)[0, :, 2 : 7 * n : 7]  # (T, n)
    sim.close()
    return float(np.abs(z - PARK_Z).max())


def calibration_report(spec: WorldSpec | None = None) -> dict:
    spec = spec or WorldSpec()
    return {
        "dt": spec.physics.dt,
        "substeps": spec.physics.substeps,
        "ball_racket_solref": list(spec.contact.ball_racket_solref),
        "ball_racket": [b.as_dict() for b in measure_bounce("racket", spec=spec)],
        "ball_ground": [b.as_dict() for b in measure_bounce("ground", spec=spec)],
        "no_tunnelling_at_15_m_s": tunnelling(15.0, spec),
        "hover_max_altitude_error_m_2s": round(hover_error(2.0, spec), 5),
    }
