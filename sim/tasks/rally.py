"""The rally's ball skills: Receive, Pass, Set and Attack, and `SendBall`, the skill that sends
the ball to a zone, which all but Attack are."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from sim.ballistics import (
    GRAVITY,
    RESTITUTION,
    predicted_crossing,
    predicted_landing,
    unit,
)
from sim.observations import BALL_SKILL
from sim.referee import REASON_CODE, REASONS, Reason
from sim.tasks.ball import FLEW_BADLY, REPO, BallTask, Serve
from sim.tasks.banks import ball_rows, load_ball_bank
from sim.tasks.base import ALL, Worlds


class SendBall(BallTask):
    """A skill that sends the ball to a zone: success when, after its one legal hit, the ball
    comes down through TARGET_HEIGHT within SUCCESS_RADIUS of TARGET (in the team frame).

    After-hit terms measure the predicted descent point (ballistic, so it is fixed at the hit):
    `anchor*` pay it on every step of the flight, `quality*` once at the hit (no reward for
    keeping the ball up longer); `apex` pays the apex height against APEX once, as it turns.
    """

    obs_dim = BALL_SKILL
    episode_s = 4.0
    TARGET: ClassVar[tuple[float, float]]
    TARGET_HEIGHT: ClassVar[float]
    APEX: ClassVar[float]
    SUCCESS_RADIUS: ClassVar[float] = 1.0
    default_weights = {
        "dist_to_ball": 2.0, "hit": 40.0, "altitude": -1.0, "tilt": -1.0,
        "anchor": 0.0, "anchor_wide": 0.0, "quality": 0.0, "quality_wide": 0.0, "apex": 0.0, "success": 20.0,
        "ground": -10.0, "wrong_hit": -10.0, "drone_fault": -50.0, "intercept": 0.0, "aim": 0.0, "centre": 0.0,
        "push": 0.0,
    }
    WIDE: ClassVar[float] = 0.25  # length scale (1/m) of the wide after-hit terms
    STILL_APEXES: ClassVar[tuple[float, ...]] = ()  # see plan_normal

    def setup(self) -> None:
        super().setup()
        self.apex_paid = np.zeros(self.batch, dtype=bool)
        self.error = np.full(self.batch, np.nan)
        self._first_after = np.zeros(self.batch, dtype=bool)

    def observe(self):
        return self.ball_obs()

    def desired_velocity(self, at: np.ndarray, height: np.ndarray, worlds: Worlds = ALL,
                         apex: float | None = None) -> np.ndarray:
        """(N, 3): the ball velocity that, leaving the racket at `at` (N, 2) and `height` (N,), comes
        down through TARGET_HEIGHT at TARGET after an apex at `apex` (default APEX)."""
        rise = np.maximum((self.APEX if apex is None else apex) - height, 0.05)
        v_up = np.sqrt(2.0 * GRAVITY * rise)
        fall = np.sqrt(2.0 * np.maximum(height + rise - self.TARGET_HEIGHT, 0.0) / GRAVITY)
        flight = v_up / GRAVITY + fall
        return np.concatenate([(np.asarray(self.TARGET) - at) / flight[:, None], v_up[:, None]], -1)

    def plan_bounce(self, at, height, v_in, worlds=ALL):
        """With STILL_APEXES, the apex among them at which a still racket's bounce (restitution
        RESTITUTION) gives the ball the speed it needs: the first touch of a fast ball returns it
        with the racket nearly still. Otherwise the fixed APEX (a set has to push)."""
        if not self.STILL_APEXES:
            return super().plan_bounce(at, height, v_in, worlds)
        best = best_out = best_gap = None
        for apex in self.STILL_APEXES:
            v_out = self.desired_velocity(at, height, worlds, apex)
            normal = unit(v_out - v_in)
            into = -np.einsum("bi,bi->b", v_in, normal)
            gap = np.abs(np.einsum("bi,bi->b", v_out, normal) / np.maximum(into, 1e-6) - RESTITUTION)
            if best is None:
                best, best_out, best_gap = normal, v_out, gap
            else:
                better = (gap < best_gap)[:, None]
                best, best_out = np.where(better, normal, best), np.where(better, v_out, best_out)
                best_gap = np.minimum(gap, best_gap)
        return best, best_out

    def judge(self, states, sensors):
        judged = self.referee.step(states, sensors)
        team = self.teams[self.trained]
        state = self.drone_state()
        ball, vel = self.ball()
        hit_now, before = self.hit_step(judged)
        self.peak = np.where(self.hit, np.maximum(self.peak, ball[:, 2]), 0.0)
        after = self.hit & ~hit_now
        crossing, reaches = predicted_crossing(ball, vel, self.TARGET_HEIGHT)
        d_target = np.linalg.norm(crossing - self.TARGET, axis=1)
        d_target = np.where(reaches, d_target, d_target + self.TARGET_HEIGHT - ball[:, 2])
        ball_z = self.sim.offsets["qpos"].start + 7 * self.n + 2
        prev_z = states[:, 0, ball_z]
        came_down = after & (vel[:, 2] < 0) & (ball[:, 2] <= self.TARGET_HEIGHT) & (self.peak >= self.TARGET_HEIGHT)
        came_down &= prev_z > self.TARGET_HEIGHT - 0.25  # it crossed in this step
        miss = np.linalg.norm(ball[:, :2] - self.TARGET, axis=1)
        apex_now = after & (vel[:, 2] < 0) & ~self.apex_paid
        self.apex_paid |= apex_now
        referee_done, reason = judged.done, judged.reason
        success = came_down & (miss <= self.SUCCESS_RADIUS) & (judged.touches[:, team] == 1) & ~referee_done
        done = referee_done | came_down
        own_fault = referee_done & (judged.fault_team == team)
        drone_fault = own_fault & np.isin(reason, FLEW_BADLY)
        narrow, wide = 1.0 / (1.0 + (1.2 * d_target) ** 2), 1.0 / (1.0 + (self.WIDE * d_target) ** 2)
        terms = {
            **self.approach_terms(state, ball, hit_now, before),
            **self.racket_terms(states, sensors, state, ball, vel, hit_now, before),
            "anchor": after * narrow,
            "anchor_wide": after * wide,
            # one step after the hit the ball is in free flight: its descent point is known
            "quality": (after & self._first_after) * narrow,
            "quality_wide": (after & self._first_after) * wide,
            "apex": apex_now / (1.0 + 2.0 * np.abs(self.peak - self.APEX)),
            "success": success,
            "ground": (own_fault & (reason == REASON_CODE[Reason.DRONE_LOW])),
            "wrong_hit": (own_fault & (reason == REASON_CODE[Reason.WRONG_HIT])),
            "drone_fault": drone_fault,
        }
        self._first_after = hit_now.copy()
        self.outcome = np.where(referee_done, reason, np.where(came_down, -2, self.outcome))
        self.fault_team = np.where(referee_done, judged.fault_team, self.fault_team)
        self.error = np.where(came_down, miss, np.nan)
        return terms, done, success

    def finish(self, worlds, success):
        names = []
        for s, code, hit in zip(success, self.outcome[worlds], self.hit[worlds], strict=True):
            if s:
                names.append("success")
            elif code == -2:
                names.append("off_target")
            elif code < 0:
                names.append("time_limit" if hit else "no_hit")
            else:
                names.append(REASONS[code].value)
        return self.error[worlds], names

    def reset_worlds(self, worlds: np.ndarray) -> None:
        super().reset_worlds(worlds)
        self.outcome[worlds] = -1
        self.apex_paid[worlds] = False
        self._first_after[worlds] = False


class FirstTouch(SendBall):
    """The first touch of a possession, against a frozen skill of the other team, sending the ball
    to the setter zone: down through 2.2 m near (1.5, -1.5), apex near 3.5 m. The world holds the
    other team's drones of the SOURCE task (first, mirrored to team 1's side) and the trained
    drone (last, team 0); episodes start just after the source's hit, from a bank recorded with
    its frozen skills; the other team's drones are then held where they are."""

    SOURCE: ClassVar[type[BallTask]]
    episode_s = 4.0
    TOUCHER_START = ((3.8, -0.2, 0.9), (4.2, 0.2, 1.1))  # around (4, 0, 1): docs/rules.md
    TARGET, TARGET_HEIGHT, APEX = (1.5, -1.5), 2.2, 3.5
    STILL_APEXES = tuple(np.arange(2.6, 6.01, 0.2))
    # dist_to_ball 10 and hit 150 taught Receive to clip the ball with the racket's rim (0% in 15M
    # steps): being under the ball with the racket turned to send it on pays instead (racket_plan)
    default_weights = {**SendBall.default_weights, "dist_to_ball": 2.0, "hit": 40.0, "intercept": 3.0, "aim": 3.0,
                       "centre": 50.0, "quality": 150.0, "quality_wide": 60.0, "apex": 30.0, "success": 100.0,
                       "ground": -100.0}
    WIDE = 0.5

    def setup(self) -> None:
        super().setup()
        self.setup_source_bank(self.SOURCE)

    YAW_NOISE: ClassVar[float | None] = None  # the toucher's start yaw, U(+-YAW_NOISE) (default: as roll, pitch)

    def start(self, worlds):
        rows = self.start_after_source(worlds)
        qpos, qvel = self.sim.qpos(rows), self.sim.qvel(rows)  # views: edits land in rows
        self.noisy_drone(qpos, qvel, self.trained, self.uniform(*self.TOUCHER_START, worlds.size),
                         yaw_noise=self.YAW_NOISE)
        return rows


class Receive(FirstTouch):
    """Receive the other team's frozen serve (server drone 0, team 1; receiver drone 1)."""

    name = "receive"
    teams = (1, 0)
    trained = 1
    chained = ("serve",)
    held = (0,)  # the server, after its serve

    SOURCE = Serve


class Set(SendBall):
    """Set, chained after the teammate's frozen Receive (policy chaining, as Attack after Set):
    episodes start from a bank of balls recorded just after the frozen Receive's hit, clear of its
    racket, with the setter around its post; send the ball up so that it comes down through 3.6 m
    near the attack zone (1.5, 1.5), apex near 4.5 m (docs/numbers.md).

    The paper starts Set from a Gaussian around a pass (apex 3.5 m, one direction). Measured: the
    frozen Receive's balls peak near 5 m (4.8-5.2 m, its still-racket plan), and a Set trained on
    the Gaussian set 22% of good receives in the rally chain, 13% of this bank's balls."""

    name = "set"
    chained = ("receive", *Receive.chained)
    episode_s = 5.0  # from the receive's hit: 1.2-2 s of flight before the ball comes down to the setter
    DRONE_START = ((1.8, -2.2, 1.6), (2.2, -1.8, 2.0))  # around its post (2, -2, 1.8)
    TARGET, TARGET_HEIGHT, APEX = (1.5, 1.5), 3.6, 4.5
    # The paper's per-step anchor terms (10 + 10) and apex 400 gave 35% after 27M steps, the setter
    # swatting the ball with a tilted, fast-moving racket: now one-shot quality terms and the racket
    # plan's shaping, as Receive.
    default_weights = {**SendBall.default_weights, "intercept": 3.0, "aim": 3.0, "push": 3.0, "centre": 50.0,
                       "quality": 150.0, "quality_wide": 60.0, "apex": 100.0, "success": 100.0}
    WIDE = 0.5

    # The counter-attack: a share of the episodes starts from balls just after the frozen Pass's hit.
    # Pass chains after Attack, which chains after Set, so these balls cannot be played live here:
    # they are a recorded bank (qpos `q` (N, 7), qvel `v` (N, 6), team 0's frame, clear of the
    # passer's racket), shipped beside the skills with its provenance in `PASS_BALLS_INFO`.
    PASS_BALLS: ClassVar[str] = "checkpoints/skills/banks/set_pass_balls.npz"
    PASS_SHARE: ClassVar[float] = 0.5

    def setup(self) -> None:
        super().setup()
        rows = self.record_bank(Receive, clear_of_racket=True)
        self.bank_ball = ball_rows(rows, Receive.teams)
        self.pass_ball = load_ball_bank(REPO / self.PASS_BALLS) if self.PASS_SHARE > 0 else None

    def start(self, worlds):
        count = worlds.size
        qpos, qvel, act = self.blank(count)
        self.noisy_drone(qpos, qvel, 0, self.uniform(*self.DRONE_START, count))
        pick = self.rng.integers(0, len(self.bank_ball[0]), size=count)
        qpos[:, 7:14], qvel[:, 6:12] = self.bank_ball[0][pick], self.bank_ball[1][pick]
        if self.pass_ball is not None:
            passed = np.flatnonzero(self.rng.random(count) < self.PASS_SHARE)
            pick = self.rng.integers(0, len(self.pass_ball[0]), size=passed.size)
            qpos[passed, 7:14], qvel[passed, 6:12] = self.pass_ball[0][pick], self.pass_ball[1][pick]
        self.referee.start(worlds, np.zeros(count, dtype=np.int64), ball_x=qpos[:, 7])
        self.referee.in_serve[worlds] = False
        return self.sim.make_states(qpos, qvel, act)


class Attack(BallTask):
    """Attack after the teammate's frozen Set: spike the ball into the other half on the requested
    side, (-5, -2) (left) or (-5, 2) (right), hitting it near 3.6 m (docs/numbers.md). The world
    holds the setter (drone 0) and the attacker (drone 1); episodes start just after the set."""

    name = "attack"
    obs_dim = BALL_SKILL + 2
    teams = (0, 0)
    trained = 1
    chained = ("set", *Set.chained)
    held = (0,)  # the setter, after its set
    episode_s = 4.0
    IN_COURT = ("success", "wrong_side")  # in, on the side asked for or the other
    ATTACKER_START = ((1.8, 1.3, 2.3), (2.2, 1.7, 2.7))  # Att's start, docs/rules.md
    ANCHORS = np.array([[-5.0, -2.0], [-5.0, 2.0]])  # left, right (the attacker faces -x)
    HIT_HEIGHT = 3.6
    FLIGHT_S = 0.9  # racket_plan's spike: from the hit to the anchor in this time (clears the net)
    ALTITUDE, MAX_TILT = (0.8, 4.0), 1.0  # it rises to meet the set near 3.6 m and leans into the spike
    WIDE = 0.25
    default_weights = {
        "dist_to_ball": 2.0, "hit": 20.0, "hit_height": 100.0, "altitude": -1.0, "tilt": -1.0,
        "intercept": 2.0, "aim": 2.0, "push": 0.0, "centre": 50.0, "quality": 150.0, "quality_wide": 60.0,
        "toward": 1.0, "downward": 0.0,
        "landed": 5.0, "success": 100.0, "net": -10.0, "ground": -10.0, "wrong_hit": -10.0, "drone_fault": -50.0,
    }

    def setup(self) -> None:
        super().setup()
        rows = self.record_bank(Set, clear_of_racket=True)
        self.bank = self.transplant(rows, Set.teams, mirror=False)
        self.side = np.zeros(self.batch, dtype=np.int64)
        self._first_after = np.zeros(self.batch, dtype=bool)
        self._landing = np.zeros((self.batch, 2))
        self._wrong_side = np.zeros(self.batch, dtype=bool)

    def start(self, worlds):
        count = worlds.size
        rows = self.bank[self.rng.integers(0, len(self.bank), size=count)].copy()
        qpos, qvel = self.sim.qpos(rows), self.sim.qvel(rows)
        self.noisy_drone(qpos, qvel, 1, self.uniform(*self.ATTACKER_START, count))
        self.side[worlds] = self.rng.integers(0, 2, size=count)
        touched = np.zeros((count, self.n), dtype=bool)
        touched[:, 0] = True
        self.referee.set_state(worlds, turn=np.zeros(count, dtype=np.int64), touched=touched,
                               last_team=np.zeros(count, dtype=np.int64), ball_x=qpos[:, 7 * self.n],
                               last_drone=np.zeros(count, dtype=np.int64))
        return rows

    def context(self, worlds: np.ndarray) -> np.ndarray:
        return np.eye(2)[self.side[worlds]]

    def observe(self):
        return self.ball_obs(np.eye(2)[self.side])

    def desired_velocity(self, at, height, worlds=ALL):
        t = self.FLIGHT_S
        anchor = self.ANCHORS[self.side[worlds]]
        vz = (-height + 0.5 * GRAVITY * t**2) / t
        return np.concatenate([(anchor - at) / t, vz[:, None]], -1)

    def judge(self, states, sensors):
        judged = self.referee.step(states, sensors)
        state = self.drone_state()
        ball, vel = self.ball()
        hit_now, before = self.hit_step(judged)
        first_after = self.hit & ~hit_now & self._first_after  # one step after the hit: in free flight
        anchor = self.ANCHORS[self.side]
        d_anchor = np.linalg.norm(predicted_landing(ball, vel, self.spec.ball.radius) - anchor, axis=1)
        done, reason, fault_team = judged.done, judged.reason, judged.fault_team
        end = judged.ball_at_end[:, :2]
        landed = done & (reason == REASON_CODE[Reason.BALL_LANDED]) & (fault_team == 1) & self.hit
        right_side = np.sign(end[:, 1]) == np.sign(anchor[:, 1])
        success = landed & right_side
        own = done & (fault_team == 0)
        drone_fault = own & np.isin(reason, FLEW_BADLY)
        terms = {
            **self.approach_terms(state, ball, hit_now, before),
            **self.racket_terms(states, sensors, state, ball, vel, hit_now, before),
            "hit_height": hit_now / (1.0 + 2.0 * np.abs(ball[:, 2] - self.HIT_HEIGHT)),
            "quality": first_after / (1.0 + (1.2 * d_anchor) ** 2),
            "quality_wide": first_after / (1.0 + (self.WIDE * d_anchor) ** 2),
            "toward": first_after * (vel[:, 0] < 0),
            "downward": first_after * (vel[:, 2] < 0),
            "landed": landed,
            "success": success,
            "net": (own & (reason == REASON_CODE[Reason.BALL_IN_NET])),
            "ground": (own & (reason == REASON_CODE[Reason.DRONE_LOW])),
            "wrong_hit": (own & (reason == REASON_CODE[Reason.WRONG_HIT])),
            "drone_fault": drone_fault,
        }
        self._first_after = hit_now.copy()
        self.outcome = np.where(done, reason, self.outcome)
        self.fault_team = np.where(done, fault_team, self.fault_team)
        self._landing = np.where(done[:, None], end, self._landing)
        self._wrong_side = np.where(done, landed & ~right_side, self._wrong_side)
        return terms, done, success

    def finish(self, worlds, success):
        landed = np.isin(self.outcome[worlds], [REASON_CODE[Reason.BALL_LANDED], REASON_CODE[Reason.BALL_OUT]])
        error = np.linalg.norm(self._landing[worlds] - self.ANCHORS[self.side[worlds]], axis=1)
        names = []
        for s, code, team, hit, wrong in zip(success, self.outcome[worlds], self.fault_team[worlds], self.hit[worlds],
                                             self._wrong_side[worlds], strict=True):
            if s:
                names.append("success")
            elif wrong:
                names.append("wrong_side")
            elif code < 0:
                names.append("time_limit" if hit else "no_hit")
            else:
                names.append(REASONS[code].value + ("" if team != 1 else "_opponent"))
        return np.where(landed & self.hit[worlds], error, np.nan), names

    def reset_worlds(self, worlds: np.ndarray) -> None:
        super().reset_worlds(worlds)
        self.outcome[worlds] = -1
        self._first_after[worlds] = False


class Pass(FirstTouch):
    """Pass: the first touch against the other team's frozen Set and Attack (their setter drone 0
    and attacker drone 1, team 1; the passer drone 2), told the side the attack was aimed at."""

    name = "pass"
    obs_dim = BALL_SKILL + 2
    teams = (1, 1, 0)
    trained = 2
    chained = ("attack", *Attack.chained)
    held = (0, 1)  # the other team's setter and attacker, after the attack
    # In a rally the passer waits wherever its last position skill left it: measured in the live
    # game, at (4.5, 0, 1.45) and yawed 33 degrees (the position skills hold position, not heading),
    # where a passer trained from (4, 0, 1) at yaw +-0.1 rad touched 2% of attacks.
    TOUCHER_START = ((3.8, -0.3, 0.9), (4.7, 0.3, 1.6))
    YAW_NOISE = 0.7

    SOURCE = Attack

    def observe(self):
        return self.ball_obs(self.flag)
