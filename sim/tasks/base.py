"""The task base: B worlds of one Stage I task, stepping, auto-reset, held drones, rewards, and
the banks of states recorded at a frozen skill's hit (`record_hit_bank`, policy chaining).

A task declares only what differs from the others: the drones its world holds, how an episode
starts, which frozen skills play inside it (policy chaining), its reward terms, when it ends and
its success test. `judge` returns the terms unweighted and named; `SkillTask.weigh` applies the
weights (`default_weights`, overridable from config) in one place, as MuJoCo Playground does.

Frozen partner skills are callables `obs (N, d) -> actions (N, 4)` supplied by the caller
(`workers` wraps trained networks), so this package needs neither torch nor a checkpoint.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from sim.batch import BatchSim
from sim.control import PositionController
from sim.errors import UserError
from sim.frames import euler_to_quat
from sim.game import ANGLE_NOISE, VELOCITY_NOISE
from sim.observations import drone_states
from sim.referee import MIN_ALTITUDE
from sim.spec import WorldSpec

Policy = Callable[[np.ndarray], np.ndarray]
Worlds = np.ndarray | slice  # indices of some of a task's worlds
ALL = slice(None)
UPRIGHT = 0.9  # up-vector z above this counts as upright (about 25 degrees of tilt)
PARK_BALL = (-3.0, 0.0, 0.1)  # where tasks without a ball leave it, at rest on the ground


def hover_reward(distance: np.ndarray, up_z: np.ndarray, spin_z: np.ndarray, scale: float) -> np.ndarray:
    """The reference code's hover reward (docs/numbers.md): scale * (r_pose + r_pose * (r_up + r_spin))."""
    r_pose = 1.0 / (1.0 + (1.2 * distance) ** 2)
    r_up = ((up_z + 1.0) / 2.0) ** 2
    r_spin = 1.0 / (1.0 + spin_z**4)
    return scale * (r_pose + r_pose * (r_up + r_spin))


@dataclass
class TaskStep:
    obs: np.ndarray  # (B, obs_dim): after auto-reset where an episode ended
    final_obs: np.ndarray  # (B, obs_dim): before the auto-reset (to bootstrap timed-out episodes)
    reward: np.ndarray  # (B,)
    done: np.ndarray  # (B,) bool: the episode ended (terminated or timed out)
    timeout: np.ndarray  # (B,) bool: it ended by its time limit (bootstrap the value there)
    success: np.ndarray  # (B,) bool, valid where done
    error: np.ndarray  # (B,) float: target error (m) of finished episodes, nan where none
    failure: list[str]  # per finished episode (batch order): why it failed, or "success"
    terms: dict[str, np.ndarray]  # the reward terms, unweighted, (B,) each


class SkillTask:
    """B worlds of one Stage I task for the drone `trained` (index in the world)."""

    name: ClassVar[str]
    obs_dim: ClassVar[int]
    teams: ClassVar[tuple[int, ...]] = (0,)
    trained: ClassVar[int] = 0
    chained: ClassVar[tuple[str, ...]] = ()  # frozen skills that play inside the task
    # Drones a position controller holds where their episode started: the frozen partners, after
    # their hit (left to hover open-loop, the other team's attacker flew on over the net into the passer)
    held: ClassVar[tuple[int, ...]] = ()
    episode_s: ClassVar[float] = 5.0
    default_weights: ClassVar[dict[str, float]] = {}
    # For a skill that sends the ball over the net: the episode ends (`finish`'s names) in which its
    # one legal hit landed in the other team's court, wherever it aimed (`in_court_rate`)
    IN_COURT: ClassVar[tuple[str, ...]] = ()

    def __init__(self, batch: int, seed: int = 0, nthread: int | None = None,
                 weights: Mapping[str, float] | None = None, partners: Mapping[str, Policy] | None = None,
                 bank_size: int = 2048) -> None:
        unknown = set(weights or {}) - set(self.default_weights)
        if unknown:
            raise UserError(f"unknown reward weights for {self.name}: {sorted(unknown)}; "
                            f"known: {sorted(self.default_weights)}")
        missing = set(self.chained) - set(partners or {})
        if missing:
            raise UserError(f"{self.name} chains the frozen skills {list(self.chained)}; missing: {sorted(missing)}")
        self.weights = {**self.default_weights, **(weights or {})}
        self.partners = dict(partners or {})
        self.batch = batch
        self.rng = np.random.default_rng(seed)
        self.sim = BatchSim(batch, WorldSpec(teams=self.teams), nthread=nthread)
        self.spec = self.sim.spec
        self.n = self.spec.n_drones
        self.max_steps = round(self.episode_s * self.spec.physics.control_hz)
        self.t = np.zeros(batch, dtype=np.int64)
        self.hover = self.spec.drone.hover_action
        self.bank_size = bank_size
        self.hold = np.zeros((batch, self.n, 3))  # where each drone's episode started (see `held`)
        self.autopilot = PositionController(self.spec.drone)  # holds drones (`hold_drone`)
        self.setup()
        self.reset_worlds(np.arange(batch))

    # ---------------------------------------------------------------- what a task declares
    def setup(self) -> None:
        """Per-task arrays and banks, before the first reset."""

    def start(self, worlds: np.ndarray) -> np.ndarray:
        """Full-physics states (N, nstate) for new episodes in `worlds`; set per-world task state."""
        raise NotImplementedError

    def observe(self) -> np.ndarray:
        raise NotImplementedError

    def judge(self, states: np.ndarray, sensors: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        """After a control step: the reward terms, unweighted and named as in `default_weights`
        (B,) each, terminated (B,), success (B,)."""
        raise NotImplementedError

    def finish(self, worlds: np.ndarray, success: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """Target errors (N,) and failure names (N,) of the episodes that ended in `worlds`."""
        return np.full(len(worlds), np.nan), ["success" if s else "failed" for s in success]

    def context(self, worlds: np.ndarray) -> np.ndarray:
        """(N, k): what the episodes in `worlds` were asked to do, for a skill chained after this one
        (Attack: its side, which the other team's Pass observes)."""
        return np.zeros((len(worlds), 0))

    # ---------------------------------------------------------------------- shared machinery
    def weigh(self, terms: dict[str, np.ndarray]) -> np.ndarray:
        """The reward: every term times its weight, the one place weights are applied."""
        reward = np.zeros(self.batch)
        for key, term in terms.items():
            reward = reward + self.weights[key] * term
        return reward

    def reset_worlds(self, worlds: np.ndarray) -> None:
        if worlds.size == 0:
            return
        self.sim.set_states(worlds, self.start(worlds))
        self.hold[worlds] = self.sim.qpos()[worlds, : 7 * self.n].reshape(worlds.size, self.n, 7)[:, :, :3]
        self.t[worlds] = 0

    def reset(self) -> np.ndarray:
        self.reset_worlds(np.arange(self.batch))
        return self.observe()

    def actions_for(self, action: np.ndarray) -> np.ndarray:
        """(B, n, 4): the trained drone's action, the `held` drones held at their starts, the
        others hover open-loop."""
        full = np.full((self.batch, self.n, 4), self.hover)
        full[:, self.trained] = action
        everyone = np.arange(self.batch)
        for drone in self.held:
            full[:, drone] = self.hold_drone(drone, everyone, self.hold[:, drone])
        return full

    def step(self, action: np.ndarray) -> TaskStep:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.batch, 4):
            raise UserError(f"{self.name}: actions must have shape {(self.batch, 4)}, got {action.shape}")
        out = self.sim.step(np.clip(self.actions_for(action), -1.0, 1.0))
        self.t += 1
        terms, terminated, success = self.judge(out.states, out.sensors)
        terminated = terminated | out.diverged
        success = success & ~out.diverged
        timeout = ~terminated & (self.t >= self.max_steps)
        done = terminated | timeout
        reward = self.weigh(terms)
        ended = np.flatnonzero(done)
        error = np.full(self.batch, np.nan)
        failure: list[str] = []
        final = self.observe()
        if ended.size:
            error[ended], failure = self.finish(ended, success[ended])
            self.reset_worlds(ended)
            obs = self.observe()
        else:
            obs = final
        return TaskStep(obs, final, reward, done, timeout, success, error, failure, terms)

    def close(self) -> None:
        self.sim.close()

    # ------------------------------------------------------------------------------ helpers
    def drone_state(self, drone: int | None = None) -> np.ndarray:
        """(B, 23) world-frame state of one drone (team 0's frame: Stage I worlds are team 0's)."""
        states = drone_states(self.sim.qpos(), self.sim.qvel(), self.sim.act(), self.n)
        return states[:, self.trained if drone is None else drone]

    def ball(self) -> tuple[np.ndarray, np.ndarray]:
        q, v = self.sim.qpos(), self.sim.qvel()
        return q[:, 7 * self.n : 7 * self.n + 3], v[:, 6 * self.n : 6 * self.n + 3]

    def noisy_drone(self, qpos: np.ndarray, qvel: np.ndarray, drone: int, pos: np.ndarray,
                    angle_noise: float = ANGLE_NOISE, velocity_noise: float = VELOCITY_NOISE,
                    yaw_noise: float | None = None) -> None:
        count = pos.shape[0]
        angles = self.rng.uniform(-angle_noise, angle_noise, size=(count, 3))
        if yaw_noise is not None:
            angles[:, 2] = self.rng.uniform(-yaw_noise, yaw_noise, size=count)
        qpos[:, 7 * drone : 7 * drone + 3] = pos
        qpos[:, 7 * drone + 3 : 7 * drone + 7] = euler_to_quat(angles[:, 0], angles[:, 1], angles[:, 2])
        qvel[:, 6 * drone : 6 * drone + 6] = self.rng.uniform(-velocity_noise, velocity_noise, size=(count, 6))

    def blank(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        qpos = np.zeros((count, self.sim.model.nq))
        qvel = np.zeros((count, self.sim.model.nv))
        qpos[:, 7 * self.n : 7 * self.n + 3] = PARK_BALL
        qpos[:, 7 * self.n + 3] = 1.0
        act = np.full((count, self.sim.model.nu), (self.hover + 1.0) / 2.0)
        return qpos, qvel, act

    def uniform(self, low, high, count: int) -> np.ndarray:
        low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        return low + (high - low) * self.rng.random((count, low.size))

    def record_bank(self, task_cls: type[SkillTask], **options):
        """`record_hit_bank` of this task's frozen partner `task_cls.name` in its own task, with the
        partners that task chains in turn (options: clear_of_racket, with_context)."""
        return record_hit_bank(task_cls, self.partners[task_cls.name], self.bank_size,
                               seed=int(self.rng.integers(1 << 31)),
                               partners={name: self.partners[name] for name in task_cls.chained}, **options)

    def hold_drone(self, drone: int, worlds: np.ndarray, target: np.ndarray | None = None) -> np.ndarray:
        """PRT actions (N, 4) of the position controller holding `drone` of `worlds` at `target`
        (default: where it is, kept at least 1 m from the net)."""
        state = drone_states(self.sim.qpos(), self.sim.qvel(), self.sim.act(), self.n)[worlds, drone]
        if target is None:
            target = state[:, :3].copy()
            side = 1.0 if self.teams[drone] == 0 else -1.0
            target[:, 0] = side * np.maximum(side * target[:, 0], 1.0)
        quat = self.sim.qpos()[worlds, 7 * drone + 3 : 7 * drone + 7]
        omega = self.sim.qvel()[worlds, 6 * drone + 3 : 6 * drone + 6]
        yaw = np.arctan2(state[:, 14], state[:, 13])  # keep its heading: only the position is held
        return self.autopilot(state[:, :3], quat, state[:, 7:10], omega, target, yaw=yaw)

    def drone_faults(self, states: np.ndarray, sensors: np.ndarray, drone: int) -> np.ndarray:
        """(B,) the drone went below the referee's MIN_ALTITUDE, touched the ground, or crossed the net,
        in any substep."""
        q = states[:, :, self.sim.offsets["qpos"].start + 7 * drone :][:, :, :3]
        grounded = (sensors[:, :, self.sim.layout.drone_ground.start + drone] > 0).any(axis=1)
        low = (q[..., 2] < MIN_ALTITUDE).any(axis=1) | grounded
        team = self.teams[drone]
        across = (q[..., 0] < 0).any(axis=1) if team == 0 else (q[..., 0] > 0).any(axis=1)
        return low | across


def record_hit_bank(task_cls: type[SkillTask], policy: Policy, size: int, seed: int = 0,
                    batch: int = 256, max_episodes: int = 20, clear_of_racket: bool = False,
                    partners: Mapping[str, Policy] | None = None, with_context: bool = False):
    """Full-physics states (size, nstate) at the moment `policy` (frozen, deterministic) hits the
    ball in `task_cls`'s episodes: the starts of the hover (or next skill) trained after it.
    With `with_context`, also each state's `task.context` row: (states, context).

    With `clear_of_racket` a state is taken at the first step after the hit in which the ball no
    longer touches the racket (for a skill played against the ball in flight: otherwise the
    ongoing contact would count as a second touch)."""
    task = task_cls(batch, seed=seed, nthread=None, partners=partners, bank_size=size)  # its own bank, if chained
    rows: list[np.ndarray] = []
    contexts: list[np.ndarray] = []
    obs = task.reset()
    steps = 0
    waiting = np.zeros(batch, dtype=bool)  # hit, still on the racket
    racket = task.sim.layout.ball_racket.start + task.trained
    limit = max_episodes * task.max_steps  # each world gets this many episodes to hit
    while sum(len(r) for r in rows) < size and steps < limit:
        before = task.hit.copy()
        out = task.step(policy(obs))
        obs = out.obs
        steps += 1
        hit_now = task.hit & ~before & ~out.done
        if clear_of_racket:
            waiting = (waiting | hit_now) & ~out.done
            clear = waiting & (task.sim.last_sensors[:, :, racket] == 0).all(axis=1)
            waiting &= ~clear
            new = np.flatnonzero(clear & ~hit_now)
        else:
            new = np.flatnonzero(hit_now)
        if new.size:
            rows.append(task.sim.state[new].copy())
            contexts.append(task.context(new))
    task.close()
    if not rows:
        raise UserError(f"the frozen {task_cls.name} policy never hit the ball in {steps} steps: cannot chain")
    states = np.concatenate(rows)[:size]
    return (states, np.concatenate(contexts)[:size]) if with_context else states
