"""Ball tasks (the paper's three reward phases: before the hit, after it, the end) with their
racket plans: `BallTask`, the base of every skill that hits the ball, and Serve. The rally's
skills are in `sim.tasks.rally`."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np

from sim.ballistics import (
    descent_velocity,
    predicted_crossing,
    predicted_landing,
    racket_speed,
    unit,
)
from sim.batch import BatchSim
from sim.frames import TEAM_SIGN, mirror_quat
from sim.game import BALL_START, SERVER_START
from sim.observations import SERVE, ball_skill_obs, drone_states
from sim.referee import REASON_CODE, REASONS, Reason, Referee
from sim.spec import WorldSpec
from sim.tasks.base import ALL, SkillTask, Worlds

REPO = Path(__file__).resolve().parents[2]
FLEW_BADLY = (REASON_CODE[Reason.DRONE_CROSSED_NET], REASON_CODE[Reason.DRONE_LOW])  # a drone fault of one's own


class BallTask(SkillTask):
    """A ball skill: before its hit, after its hit, end (the paper's three reward phases)."""

    ALTITUDE: ClassVar[tuple[float, float]] = (0.8, 3.0)  # before the hit, heights outside cost `altitude`
    MAX_TILT: ClassVar[float] = 0.6  # before the hit, tilt (rad) beyond this costs `tilt` (and yaw beyond 0.5)

    def setup(self) -> None:
        self.referee = Referee(self.batch, self.sim.layout, self.spec, qpos_start=self.sim.offsets["qpos"].start)
        self.hit = np.zeros(self.batch, dtype=bool)  # the trained drone has hit the ball
        self.outcome = np.full(self.batch, -1, dtype=np.int64)  # referee reason code at the end
        self.fault_team = np.full(self.batch, -1, dtype=np.int64)
        self.peak = np.zeros(self.batch)

    def reset_worlds(self, worlds: np.ndarray) -> None:
        super().reset_worlds(worlds)
        self.hit[worlds] = False
        self.peak[worlds] = 0.0

    def actions_for(self, action: np.ndarray) -> np.ndarray:
        """A ball skill ends at its hit (docs/numbers.md): after it, while the ball flies on to be
        judged, a position controller holds the drone where it is (in a game its hover takes
        over), so the policy is judged by the ball alone and cannot fly after it."""
        full = super().actions_for(action)
        done_serving = np.flatnonzero(self.hit)
        if done_serving.size:
            full[done_serving, self.trained] = self.hold_drone(self.trained, done_serving)
        return full

    def setup_source_bank(self, source: type[BallTask]) -> None:
        """The other team's frozen `source` skill plays first: a bank of states just after its hit,
        clear of its racket, seen from our side (its drones first), with what it was asked."""
        rows, self.bank_context = self.record_bank(source, clear_of_racket=True, with_context=True)
        self.bank = self.transplant(rows, source.teams, mirror=True)
        self.flag = np.zeros((self.batch, self.bank_context.shape[1]))  # what the other team's skill was asked
        self.source_drones = len(source.teams)

    def start_after_source(self, worlds: np.ndarray) -> np.ndarray:
        """States (N, nstate) drawn from the source bank for `worlds`, their flags set and the
        referee told the other team has played the ball (at most one touch each)."""
        count, k = worlds.size, self.source_drones
        pick = self.rng.integers(0, len(self.bank), size=count)
        rows = self.bank[pick].copy()
        self.flag[worlds] = self.bank_context[pick]
        touched = np.zeros((count, self.n), dtype=bool)
        touched[:, :k] = True
        self.referee.set_state(worlds, turn=np.ones(count, dtype=np.int64), touched=touched,
                               last_team=np.ones(count, dtype=np.int64), ball_x=self.sim.qpos(rows)[:, 7 * self.n],
                               last_drone=np.full(count, k - 1))
        return rows

    def ball_obs(self, extra: np.ndarray | None = None) -> np.ndarray:
        """(B, 34 + extra): the ball-skill observation of the trained drone (sim.observations)."""
        return ball_skill_obs(self.drone_state(), *self.ball(), ~self.hit, extra)

    def desired_velocity(self, at: np.ndarray, height: np.ndarray, worlds: Worlds = ALL) -> np.ndarray:
        """(N, 3): the ball velocity the skill wants as the ball leaves a racket at `at` (N, 2),
        `height` (N,), in the N `worlds` (for what each world's episode asks: Attack's side)."""
        raise NotImplementedError

    def racket_plan(self, state: np.ndarray, ball: np.ndarray, vel: np.ndarray, worlds: Worlds = ALL
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Before the hit: the horizontal distance (N,) from the drone to where the ball will come
        down to its racket, the racket normal (N, 3) that would send it on as `desired_velocity`
        asks, and the racket's speed along that normal (N,) the bounce needs (restitution e:
        v_out.n = -e v_in.n + (1 + e) u). Rows are those of `worlds` (default: every world)."""
        drone = self.spec.drone
        height = state[:, 2] + drone.racket_z + drone.racket_half_height + self.spec.ball.radius
        at, reaches = predicted_crossing(ball, vel, height)
        miss = np.linalg.norm(at - state[:, :2], axis=1) + np.where(reaches, 0.0, np.maximum(height - ball[:, 2], 0))
        v_in = descent_velocity(ball, vel, height)
        normal, v_out = self.plan_bounce(at, height, v_in, worlds)
        return miss, normal, racket_speed(v_in, v_out, normal)

    def plan_bounce(self, at: np.ndarray, height: np.ndarray, v_in: np.ndarray, worlds: Worlds = ALL
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The unit racket normal (N, 3) turning `v_in` into `desired_velocity`, and that velocity
        (a frictionless bounce changes the ball's velocity along the normal only: n ~ v_out - v_in)."""
        v_out = self.desired_velocity(at, height, worlds)
        return unit(v_out - v_in), v_out

    def hit_step(self, judged) -> tuple[np.ndarray, np.ndarray]:
        """Records this step's first legal hit of the trained drone; returns it and the steps
        before any hit, (B,) bool each."""
        hit_now = (judged.legal_hits[:, self.trained] > 0) & ~self.hit
        before = ~self.hit & ~hit_now
        self.hit |= hit_now
        return hit_now, before

    def approach_terms(self, state: np.ndarray, ball: np.ndarray, hit_now: np.ndarray, before: np.ndarray) -> dict:
        """The paper's before-hit terms: close to the ball, the hit itself, altitude and tilt bounds."""
        d_ball = np.linalg.norm(ball - state[:, :3], axis=1)
        tilt = np.arccos(np.clip(state[:, 18], -1, 1))
        yaw = np.abs(np.arctan2(state[:, 14], state[:, 13]))
        low, high = self.ALTITUDE
        return {
            "dist_to_ball": before / (1.0 + d_ball**2),
            "hit": hit_now,
            "altitude": before * (np.maximum(state[:, 2] - high, 0) + np.maximum(low - state[:, 2], 0)),
            "tilt": before * (np.maximum(tilt - self.MAX_TILT, 0) + np.maximum(yaw - 0.5, 0)),
        }

    def racket_terms(self, states, sensors, state, ball, vel, hit_now, before) -> dict:
        """Not in the paper: where to be and how to hold the racket before the hit (racket_plan),
        and a hit on the racket's centre (rim hits glance off; Receive learnt them)."""
        centre = hit_now * self.racket_centring(states, sensors, self.trained)
        return {**self.plan_terms(state, ball, vel, before), "centre": centre}

    def plan_terms(self, state: np.ndarray, ball: np.ndarray, vel: np.ndarray, before: np.ndarray) -> dict:
        """The racket plan's shaping terms (weights intercept, aim, push), before the hit."""
        miss, normal, push = self.racket_plan(state, ball, vel)
        near = before / (1.0 + np.linalg.norm(ball - state[:, :3], axis=1) ** 2)
        alignment = np.clip(np.einsum("bi,bi->b", state[:, 16:19], normal), 0.0, 1.0)
        speed = np.einsum("bi,bi->b", state[:, 7:10], normal)
        return {
            "intercept": before / (1.0 + (3.0 * miss) ** 2),
            "aim": near * alignment**8,
            "push": near / (1.0 + (speed - push) ** 2),
        }

    def racket_centring(self, states: np.ndarray, sensors: np.ndarray, drone: int) -> np.ndarray:
        """(B,) 1 for a ball that touched `drone`'s racket at its centre in this step, falling to 0 at the
        rim: measured in the first substep of the contact (B, substeps, ...) (0 where none)."""
        contact = sensors[:, :, self.sim.layout.ball_racket.start + drone] > 0
        if not contact.any():  # most steps: no contact, nothing to measure
            return np.zeros(self.batch)
        rows = states[np.arange(self.batch), contact.argmax(axis=1)]
        qpos = self.sim.qpos(rows)
        state = drone_states(qpos, self.sim.qvel(rows), self.sim.act(rows), self.n)[:, drone]
        ball = qpos[:, 7 * self.n : 7 * self.n + 3]
        up = state[:, 16:19]
        rel = ball - (state[:, :3] + self.spec.drone.racket_z * up)
        offset = np.linalg.norm(rel - np.einsum("bi,bi->b", rel, up)[:, None] * up, axis=1)
        return contact.any(axis=1) * np.maximum(1.0 - offset / self.spec.drone.racket_radius, 0.0)

    def transplant(self, rows: np.ndarray, source_teams: tuple[int, ...], mirror: bool) -> np.ndarray:
        """States of a world with `source_teams` drones (and the ball) as this world's: they become
        its first drones, seen from the other side when `mirror`; the other drones start blank."""
        one = BatchSim(1, WorldSpec(teams=source_teams), nthread=1)
        q, v, a = one.qpos(rows), one.qvel(rows), one.act(rows)
        one.close()
        k = len(source_teams)
        qpos, qvel, act = self.blank(rows.shape[0])
        sign = TEAM_SIGN[1] if mirror else np.ones(3)
        for src, dst in [*((i, i) for i in range(k)), (k, self.n)]:  # the drones, then the ball
            qpos[:, 7 * dst : 7 * dst + 3] = q[:, 7 * src : 7 * src + 3] * sign
            quat = q[:, 7 * src + 3 : 7 * src + 7]
            qpos[:, 7 * dst + 3 : 7 * dst + 7] = mirror_quat(quat) if mirror else quat
            qvel[:, 6 * dst : 6 * dst + 3] = v[:, 6 * src : 6 * src + 3] * sign
            qvel[:, 6 * dst + 3 : 6 * dst + 6] = v[:, 6 * src + 3 : 6 * src + 6]  # body-frame rates
        act[:, : 4 * k] = a[:, : 4 * k]
        return self.sim.make_states(qpos, qvel, act)




class Serve(BallTask):
    """Serve: hit the released ball once so that it lands near an anchor in the other half."""

    name = "serve"
    obs_dim = SERVE
    episode_s = 5.0
    ANCHOR = ((-5.5, -0.5), (-4.5, 0.5))
    IN_COURT = ("success",)  # its success is any legal serve that lands in the other court
    ALTITUDE, MAX_TILT = (1.2, 3.0), 0.5
    default_weights = {
        "dist_to_ball": 0.16, "hit": 10.0, "near_net": -150.0, "altitude": -1.0, "tilt": -1.0,
        "anchor": 16.0, "anchor_wide": 8.0, "in_side": 10.0, "high_ball": 1.5, "ground": -0.1,
        "wrong_hit": -10.0,
        "drone_fault": -50.0,
    }

    def setup(self) -> None:
        super().setup()
        self.anchor = np.zeros((self.batch, 2))

    def start(self, worlds):
        count = worlds.size
        qpos, qvel, act = self.blank(count)
        self.noisy_drone(qpos, qvel, 0, self.uniform(*SERVER_START, count))
        qpos[:, 7:10] = self.uniform(*BALL_START, count)
        self.anchor[worlds] = self.uniform(*self.ANCHOR, count)
        rows = self.sim.make_states(qpos, qvel, act)
        self.referee.start(worlds, np.zeros(count, dtype=np.int64), ball_x=qpos[:, 7])
        return rows

    def observe(self):
        target = np.concatenate([self.anchor, np.zeros((self.batch, 1))], axis=1)
        return self.ball_obs(self.ball()[0] - target)

    def judge(self, states, sensors):
        judged = self.referee.step(states, sensors)
        state = self.drone_state()
        ball, vel = self.ball()
        hit_now, before = self.hit_step(judged)
        self.peak = np.maximum(self.peak, ball[:, 2])
        landing = predicted_landing(ball, vel, self.spec.ball.radius)
        d_anchor = np.linalg.norm(landing - self.anchor, axis=1)
        done = judged.done
        reason = judged.reason
        landed_there = done & (reason == REASON_CODE[Reason.BALL_LANDED]) & (judged.fault_team == 1)
        success = landed_there & (judged.touches[:, 0] == 1)
        wrong = done & (reason == REASON_CODE[Reason.WRONG_HIT])
        ground = done & (reason == REASON_CODE[Reason.DRONE_LOW])
        # not in the paper: the serve episode runs on until the ball lands, and a drone that flew
        # after its own serve across the net (or into the ground) must lose more than it gained
        drone_fault = done & (judged.fault_team == 0) & np.isin(reason, FLEW_BADLY)
        terms = {
            **self.approach_terms(state, ball, hit_now, before),
            "near_net": (before & (state[:, 0] < 4.0)),
            "anchor": self.hit * ~hit_now / (1.0 + (1.2 * d_anchor) ** 2),
            # not in the paper: a wide term, so that a serve landing 10 m off still feels its gradient
            # (the narrow term alone is flat there; Receive showed the same, docs/numbers.md)
            "anchor_wide": self.hit * ~hit_now / (1.0 + (0.25 * d_anchor) ** 2),
            "in_side": success,
            "high_ball": (done & self.hit & (self.peak > 3.0)),
            "ground": ground,
            "wrong_hit": wrong,
            "drone_fault": drone_fault,
        }
        self.outcome = np.where(done, reason, self.outcome)
        self.fault_team = np.where(done, judged.fault_team, self.fault_team)
        self._landing = judged.ball_at_end[:, :2]
        return terms, done, success

    def finish(self, worlds, success):
        error = np.linalg.norm(self._landing[worlds] - self.anchor[worlds], axis=1)
        landed = self.outcome[worlds] == REASON_CODE[Reason.BALL_LANDED]
        error = np.where(landed | (self.outcome[worlds] == REASON_CODE[Reason.BALL_OUT]), error, np.nan)
        names = []
        for s, code, team, hit in zip(success, self.outcome[worlds], self.fault_team[worlds], self.hit[worlds],
                                      strict=True):
            if s:
                names.append("success")
            elif code < 0:
                names.append("time_limit" if hit else "no_hit")
            else:
                names.append(f"{REASONS[code]}" + ("" if team != 1 else "_opponent"))
        return error, names
