"""`BatchSim`: B independent worlds stepped one 50 Hz control step at a time by `mujoco.rollout`.

Each drone's action is held over the physics substeps of a control step, so one control step
of the whole batch is one rollout call in C++ threads, without the GIL and without a Python
loop over worlds or substeps. The full state and the contact sensors of every substep come
back as arrays shaped (B, substeps, ...), for the referee.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout

from sim.control import RatePID
from sim.errors import UserError
from sim.spec import CTBR_PID_HZ, ROTORS, Physics, WorldSpec
from sim.world import Layout, build_model, layout_of

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
CTRL = mujoco.mjtState.mjSTATE_CTRL.value
XFRC = mujoco.mjtState.mjSTATE_XFRC_APPLIED.value
ACTION_MODES = ("prt", "ctbr")
# The CTBR option's world: the rate PID runs once per physics step, at 800 Hz.
CTBR_SPEC = WorldSpec(physics=Physics(dt=1.0 / CTBR_PID_HZ, substeps=16))
# A world whose coordinates pass this is treated as diverged, like a non-finite one.
DIVERGED = 1e6


def state_offsets(model: mujoco.MjModel) -> dict[str, slice]:
    """Slices of time, qpos, qvel and act inside a mjSTATE_FULLPHYSICS vector."""
    out, start = {}, 0
    for name, bit in (
        ("time", mujoco.mjtState.mjSTATE_TIME),
        ("qpos", mujoco.mjtState.mjSTATE_QPOS),
        ("qvel", mujoco.mjtState.mjSTATE_QVEL),
        ("act", mujoco.mjtState.mjSTATE_ACT),
    ):
        size = mujoco.mj_stateSize(model, bit.value)
        out[name] = slice(start, start + size)
        start += size
    return out


def prt_to_ctrl(actions: np.ndarray) -> np.ndarray:
    """PRT actions (..., 6, 4) in [-1, 1] to commanded thrust fractions (..., 24) in [0, 1].

    The reference maps a to a rotor speed sqrt(clip((a + 1) / 2)) and thrust to its square, so
    the commanded thrust fraction is clip((a + 1) / 2); MuJoCo lags that fraction.
    """
    ctrl = np.clip((actions + 1.0) * 0.5, 0.0, 1.0)
    return ctrl.reshape(*actions.shape[:-2], -1)


@dataclass
class StepOutput:
    """What one control step returns; arrays are views, valid until the next step."""

    states: np.ndarray  # (B, substeps, nstate): full physics state after each substep
    sensors: np.ndarray  # (B, substeps, nsensor): contact counts during each substep
    diverged: np.ndarray  # (B,) bool: the world's state became non-finite; it was rolled back


class BatchSim:
    """B worlds of one model (or of per-world variants), stepped together."""

    def __init__(
        self,
        batch: int,
        spec: WorldSpec | None = None,
        nthread: int | None = None,
        action_mode: str = "prt",
    ) -> None:
        if batch < 1:
            raise UserError(f"batch must be a positive number of worlds, got {batch}")
        if action_mode not in ACTION_MODES:
            raise UserError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        self.spec = spec or (CTBR_SPEC if action_mode == "ctbr" else WorldSpec())
        if action_mode == "ctbr" and not math.isclose(self.spec.physics.dt * CTBR_PID_HZ, 1.0):
            raise UserError(
                f"the CTBR rate PID runs at {CTBR_PID_HZ:g} Hz and needs a physics step of "
                f"{1 / CTBR_PID_HZ} s, got dt={self.spec.physics.dt}"
            )
        self.action_mode = action_mode
        self.batch = batch
        self.substeps = self.spec.physics.substeps
        self.model = build_model(self.spec)
        self.layout: Layout = layout_of(self.model, self.spec.n_drones)
        self.models: list[mujoco.MjModel] = [self.model] * batch
        self.nthread = max(1, nthread or os.cpu_count() or 1)
        self._pool = rollout.Rollout(nthread=self.nthread)
        self._datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self.nstate = mujoco.mj_stateSize(self.model, STATE_SPEC)
        self.offsets = state_offsets(self.model)
        self._downwash = self.spec.drone.downwash_coef > 0
        self.control_spec = CTRL | (XFRC if self._downwash else 0)
        ncontrol = mujoco.mj_stateSize(self.model, self.control_spec)
        self.state = np.zeros((batch, self.nstate))
        self._initial = np.zeros((batch, self.nstate))
        self._control = np.zeros((batch, self.substeps, ncontrol))
        self._control_ctrl = np.zeros((batch, self.substeps, self.model.nu))
        self._states = np.zeros((batch, self.substeps, self.nstate))
        self._sensors = np.zeros((batch, self.substeps, self.model.nsensordata))
        self._drone_bodies = np.arange(1, 1 + self.spec.n_drones)  # body ids; 0 is the world
        n = self.spec.n_drones
        # full-state columns of each drone's position: (n, 3)
        self._drone_pos = self.offsets["qpos"].start + 7 * np.arange(n)[:, None] + np.arange(3)
        xfrc = np.zeros((batch, self.model.nbody, 6))
        self._xfrc = xfrc[:, 1 : 1 + n]  # a view: only drone rows are ever written
        self._xfrc_flat = xfrc.reshape(batch, -1)
        self.rate_pid = RatePID((batch, self.spec.n_drones), self.spec.drone) if action_mode == "ctbr" else None
        self.reset_all()

    # ----------------------------------------------------------------------------- state access
    def reset_all(self) -> None:
        data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, data)
        row = np.empty(self.nstate)
        mujoco.mj_getState(self.model, data, row, STATE_SPEC)
        self.state[:] = row

    def make_states(
        self, qpos: np.ndarray, qvel: np.ndarray | None = None, act: np.ndarray | None = None
    ) -> np.ndarray:
        """Full-physics state rows (n, nstate) from qpos (n, nq), qvel (n, nv), act (n, nu)."""
        qpos = np.atleast_2d(qpos)
        rows = np.zeros((qpos.shape[0], self.nstate))
        rows[:, self.offsets["qpos"]] = qpos
        if qvel is not None:
            rows[:, self.offsets["qvel"]] = qvel
        if act is not None:
            rows[:, self.offsets["act"]] = act
        return rows

    def set_states(self, worlds: np.ndarray | slice, rows: np.ndarray) -> None:
        """Resets the given worlds to the given full-physics state rows."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.shape[-1] != self.nstate:
            raise UserError(f"state rows must have {self.nstate} columns, got shape {rows.shape}")
        if not np.isfinite(rows).all():
            raise UserError("state rows must be finite")
        self.state[worlds] = rows
        if self.rate_pid is not None:
            self.rate_pid.reset(worlds)

    @property
    def last_sensors(self) -> np.ndarray:
        """(B, substeps, nsensor): the contact sensors of the last control step."""
        return self._sensors

    def qpos(self, states: np.ndarray | None = None) -> np.ndarray:
        return (self.state if states is None else states)[..., self.offsets["qpos"]]

    def qvel(self, states: np.ndarray | None = None) -> np.ndarray:
        return (self.state if states is None else states)[..., self.offsets["qvel"]]

    def act(self, states: np.ndarray | None = None) -> np.ndarray:
        return (self.state if states is None else states)[..., self.offsets["act"]]

    # ------------------------------------------------------------------------ domain variation
    def vary(
        self,
        restitution: np.ndarray | None = None,
        mass_scale: np.ndarray | None = None,
        motor_tau: np.ndarray | None = None,
    ) -> None:
        """Gives each world its own model: ball-racket restitution (B,), drone mass scale (B,) and
        motor time constant (B,). None leaves a quantity at the spec value."""
        base = self.model
        pairs = [p for p in range(base.npair) if _is_ball_racket(base, p)]
        models = []
        for b in range(self.batch):
            m = copy.copy(base)
            if restitution is not None:
                m.pair_solref[pairs, 1] = damping_for_restitution(float(restitution[b]), base, pairs[0])
            if mass_scale is not None:
                m.body_mass[self._drone_bodies] = base.body_mass[self._drone_bodies] * mass_scale[b]
                m.body_inertia[self._drone_bodies] = base.body_inertia[self._drone_bodies] * mass_scale[b]
            if motor_tau is not None:
                m.actuator_dynprm[:, 0] = motor_tau[b]
            models.append(m)
        self.models = models

    # ----------------------------------------------------------------------------------- step
    def check_actions(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions, dtype=np.float64)
        want = (self.batch, self.spec.n_drones, ROTORS)
        if actions.shape != want:
            raise UserError(f"actions must have shape (B, drones, rotors) = {want}, got {actions.shape}")
        bad = ~np.isfinite(actions)
        if bad.any():
            where = np.argwhere(bad)[0]
            raise UserError(
                f"actions must be finite: {int(bad.sum())} non-finite values, the first at "
                f"world {where[0]}, drone {where[1]}, rotor {where[2]} = {actions[tuple(where)]}"
            )
        return actions

    def step(self, actions: np.ndarray) -> StepOutput:
        """One control step for all worlds with actions shaped (B, drones, 4) in the sim's mode."""
        actions = self.check_actions(actions)
        if self.action_mode == "ctbr":
            return self._step_ctbr(actions)
        return self.step_ctrl(prt_to_ctrl(actions))

    def _step_ctbr(self, actions: np.ndarray) -> StepOutput:
        """The rate PID closes its loop on every physics step, so each substep is its own call."""
        n = self.spec.n_drones
        states, sensors = self._states, self._sensors
        one_state = np.zeros((self.batch, 1, self.nstate))
        one_sensor = np.zeros((self.batch, 1, self.model.nsensordata))
        start = self.state.copy()
        omega_cols = self.offsets["qvel"].start + 6 * np.arange(n)[:, None] + np.arange(3, 6)
        for k in range(self.substeps):
            fractions = self.rate_pid(actions, self.state[:, omega_cols])  # (B, n, 4)
            self._control[:, :1, : self.model.nu] = fractions.reshape(self.batch, 1, -1)
            if self._downwash:
                self._control[:, :1, self.model.nu :] = self.downwash_xfrc()[:, None, :]
            self._initial[:] = self.state
            self._pool.rollout(self.models, self._datas, self._initial, self._control[:, :1].copy(),
                               control_spec=self.control_spec, skip_checks=True, nstep=1,
                               state=one_state, sensordata=one_sensor)
            states[:, k] = one_state[:, 0]
            sensors[:, k] = one_sensor[:, 0]
            self.state[:] = one_state[:, 0]
        self._initial[:] = start
        return self._finish()

    def step_ctrl(self, ctrl: np.ndarray) -> StepOutput:
        """One control step with thrust fractions shaped (B, 24), held over the substeps.

        Applied forces cost MuJoCo 10-20% of a step (measured), so the downwash goes in only on
        the steps where some drone is in another's downwash; rollout starts every world from
        its state alone, so no force lingers from an earlier call."""
        nu = self.model.nu
        xfrc = self.downwash_xfrc() if self._downwash else None
        if xfrc is not None and xfrc.any():
            control, spec = self._control, self.control_spec
            control[:, :, nu:] = xfrc[:, None, :]
        else:
            control, spec = self._control_ctrl, CTRL
        control[:, :, :nu] = ctrl[:, None, :]
        self._initial[:] = self.state
        self._pool.rollout(
            self.models,
            self._datas,
            self._initial,
            control,
            control_spec=spec,
            skip_checks=True,
            nstep=self.substeps,
            state=self._states,
            sensordata=self._sensors,
        )
        return self._finish()

    def _finish(self) -> StepOutput:
        last = self._states[:, -1]
        # MuJoCo resets a world whose state blows up (and warns); its clock then restarts, so a
        # clock that did not advance by one control step also marks a diverged world.
        elapsed = last[:, 0] - self._initial[:, 0]
        diverged = (
            ~np.isfinite(last).all(axis=1)
            | (np.abs(last).max(axis=1) > DIVERGED)
            | (np.abs(elapsed - self.substeps * self.spec.physics.dt) > 1e-9)
        )
        if diverged.any():
            self._states[diverged] = self._initial[diverged, None, :]
            self._sensors[diverged] = 0.0
        self.state[:] = self._states[:, -1]
        return StepOutput(self._states, self._sensors, diverged)

    def downwash_xfrc(self) -> np.ndarray:
        """Applied forces (B, nbody * 6) pushing drones down when inside another's downwash."""
        drone = self.spec.drone
        n = self.spec.n_drones
        pos = self.state[:, self._drone_pos]  # (B, n, 3)
        thrust = self.state[:, self.offsets["act"]].reshape(self.batch, n, ROTORS).sum(-1)  # (B, n)
        d = pos[:, None, :, :] - pos[:, :, None, :]  # (B, upper, lower, 3): lower minus upper
        below = -d[..., 2]  # how far the lower drone is below the upper one
        inside = (d[..., 0] ** 2 + d[..., 1] ** 2 < drone.downwash_radius**2) & (below > 0)
        fade = np.maximum(1.0 - below * (1.0 / drone.downwash_range), 0.0) * inside
        push = np.einsum("bu,bul->bl", thrust, fade) * (drone.downwash_coef * drone.max_rotor_thrust)
        self._xfrc[:, :, 2] = -push
        return self._xfrc_flat

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None


def _is_ball_racket(model: mujoco.MjModel, pair: int) -> bool:
    names = sorted(model.geom(int(g)).name for g in (model.pair_geom1[pair], model.pair_geom2[pair]))
    return names[0] == "ball" and names[1].startswith("racket")


def damping_for_restitution(restitution: float, model: mujoco.MjModel, pair: int) -> float:
    """The direct-form contact damping that gives a target restitution, at the pair's stiffness.

    For a damped spring, e = exp(-zeta pi / sqrt(1 - zeta^2)) with zeta = b / (2 sqrt(k)); the
    result is scaled by the ratio measured for the spec pair so that the spec value maps to the
    spec damping (discretisation makes the measured e differ from the continuous one).
    """
    if not 0.05 <= restitution <= 0.99:
        raise UserError(f"restitution must be in [0.05, 0.99], got {restitution}")
    k = -model.pair_solref[pair, 0]
    b_spec = -model.pair_solref[pair, 1]

    def analytic(e: float) -> float:
        ln_e = math.log(e)
        zeta = -ln_e / math.sqrt(math.pi**2 + ln_e**2)
        return 2.0 * zeta * math.sqrt(k)

    return -analytic(restitution) * b_spec / analytic(0.8)
