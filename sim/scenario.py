"""Scenarios: one game set up from a TOML file and run until its point ends (a rules debugger).

A file sets the ball, any of the six drones (others are parked out of the way at hover), the
rules state (whose turn, who touched last, the touched flags, serve or rally) and a time limit:

    description = "the ball lands in team 0's half"
    time_limit = 3.0                 # seconds; the point is a draw by time limit after it
    [ball]
    pos = [3.0, 0.0, 2.0]
    vel = [0.0, 0.0, 0.0]            # optional
    [rules]                          # all optional
    turn = 0                         # the team that may touch next (default: the ball's half)
    last_team = 1                    # the team that touched last; -1 for none (default)
    touched = [false, false, false, false, false, false]
    serve = false
    [drones.0]                       # "0" ... "5"
    pos = [4.0, 0.0, 1.5]
    vel = [0.0, 0.0, 0.0]            # optional
    quat = [1.0, 0.0, 0.0, 0.0]      # optional, wxyz
    thrust = "hover"                 # "hover" (held at hover thrust, the default) or "zero"
    [expect]                         # optional: winner, reason, team, drone, touches, hits
    winner = 1
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import ConfigDict, Field, ValidationError, field_validator

from sim.errors import UserError
from sim.frames import TEAM_SIGN, mirror_quat
from sim.game import GameOptions, VolleyballGame
from sim.referee import EpisodeRecord, Reason
from sim.spec import N_DRONES
from sim.tomlfiles import StrictModel, problems, read_toml

SCENARIO_DIR = Path(__file__).parent / "scenarios"
Vec3 = tuple[float, float, float]


class _Strict(StrictModel):
    model_config = ConfigDict(frozen=True)


class BallSetup(_Strict):
    pos: Vec3
    vel: Vec3 = (0.0, 0.0, 0.0)


class DroneSetup(_Strict):
    pos: Vec3
    vel: Vec3 = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    thrust: Literal["hover", "zero"] = "hover"

    @field_validator("quat")
    @classmethod
    def _unit(cls, q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        norm = float(np.linalg.norm(q))
        if norm < 1e-6:
            raise ValueError(f"quat must be a non-zero quaternion (w, x, y, z), got {q}")
        return tuple(float(x) / norm for x in q)


class RulesSetup(_Strict):
    turn: Literal[0, 1] | None = None
    last_team: Literal[-1, 0, 1] = -1
    touched: tuple[bool, bool, bool, bool, bool, bool] = (False,) * N_DRONES
    serve: bool = False


class Expect(_Strict):
    """What the point should end with; `hcsp sim scenario` compares and the tests assert it."""

    winner: Literal[0, 1] | None = None
    reason: Reason | None = None
    team: Literal[0, 1] | None = None
    drone: int | None = Field(None, ge=0, lt=N_DRONES)
    touches: tuple[int, int] | None = None
    hits: tuple[int, int, int, int, int, int] | None = None

    def mismatches(self, result: dict) -> list[str]:
        return [f"{key}: expected {want!r}, got {result[key]!r}"
                for key, want in self.model_dump(exclude_none=True, mode="json").items()
                if result[key] != (list(want) if isinstance(want, tuple) else want)]


class Scenario(_Strict):
    description: str = ""
    time_limit: float = Field(15.0, gt=0.0, le=15.0)
    ball: BallSetup
    rules: RulesSetup = RulesSetup()
    drones: dict[Literal["0", "1", "2", "3", "4", "5"], DroneSetup] = {}
    expect: Expect | None = None


def parked_drone(i: int) -> DroneSetup:
    """Where a drone the scenario does not mention waits: near its back corner, at hover."""
    team, slot = divmod(i, N_DRONES // 2)
    x, y = 5.5, (-2.5, 0.0, 2.5)[slot]
    sign = TEAM_SIGN[team]
    quat = (1.0, 0.0, 0.0, 0.0) if team == 0 else (0.0, 0.0, 0.0, 1.0)  # facing its own +x
    return DroneSetup(pos=(x * sign[0], y * sign[1], 1.0), quat=quat)


def load_scenario(path: str | Path) -> Scenario:
    return parse_scenario(read_toml(path, "scenario"), source=str(path))


def parse_scenario(data: dict, source: str = "scenario") -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise UserError(f"{source}: {problems(exc)}") from None


def mirror_scenario(scenario: Scenario) -> Scenario:
    """The same situation with the teams swapped: rotated 180 degrees about z, drone i <-> i +- 3."""
    half = N_DRONES // 2
    sign = TEAM_SIGN[1]

    def flip(v: Vec3) -> Vec3:
        return tuple(float(a * b) for a, b in zip(v, sign, strict=True))

    drones = {}
    for key, d in scenario.drones.items():
        other = (int(key) + half) % N_DRONES
        drones[str(other)] = DroneSetup(pos=flip(d.pos), vel=flip(d.vel),
                                        quat=tuple(mirror_quat(np.array(d.quat)).tolist()), thrust=d.thrust)
    rules = scenario.rules
    touched = rules.touched[half:] + rules.touched[:half]
    return Scenario(
        description=f"mirrored: {scenario.description}",
        time_limit=scenario.time_limit,
        ball=BallSetup(pos=flip(scenario.ball.pos), vel=flip(scenario.ball.vel)),
        rules=RulesSetup(turn=None if rules.turn is None else 1 - rules.turn,
                         last_team=-1 if rules.last_team < 0 else 1 - rules.last_team,
                         touched=touched, serve=rules.serve),
        drones=drones,
        expect=mirror_expect(scenario.expect),
    )


@dataclass
class ScenarioResult:
    record: EpisodeRecord
    hits: list[int]  # racket hits per drone over the whole run

    def as_dict(self) -> dict:
        return {**self.record.as_dict(), "hits": self.hits}


def mirror_expect(expect: Expect | None) -> Expect | None:
    if expect is None:
        return None
    half = N_DRONES // 2
    return Expect(
        winner=None if expect.winner is None else 1 - expect.winner,
        reason=expect.reason,
        team=None if expect.team is None else 1 - expect.team,
        drone=None if expect.drone is None else (expect.drone + half) % N_DRONES,
        touches=None if expect.touches is None else expect.touches[::-1],
        hits=None if expect.hits is None else expect.hits[half:] + expect.hits[:half],
    )


def run_scenario(scenario: Scenario) -> ScenarioResult:
    game = VolleyballGame(1, options=GameOptions(start_noise_scale=0.0), nthread=1, auto_reset=False)
    sim = game.sim
    n = game.n
    qpos = np.zeros((1, sim.model.nq))
    qvel = np.zeros((1, sim.model.nv))
    actions = np.full((1, n, 4), game.spec.drone.hover_action)
    for i in range(n):
        d = scenario.drones.get(str(i)) or parked_drone(i)
        qpos[0, 7 * i : 7 * i + 3] = d.pos
        qpos[0, 7 * i + 3 : 7 * i + 7] = d.quat
        qvel[0, 6 * i : 6 * i + 3] = d.vel
        if d.thrust == "zero":
            actions[0, i] = -1.0
    qpos[0, 7 * n : 7 * n + 3] = scenario.ball.pos
    qpos[0, 7 * n + 3] = 1.0
    qvel[0, 6 * n : 6 * n + 3] = scenario.ball.vel
    act = np.where(actions.reshape(1, -1) < -0.999, 0.0, (game.spec.drone.hover_action + 1) / 2)
    sim.set_states(np.array([0]), sim.make_states(qpos, qvel, act))
    rules = scenario.rules
    ball_x = np.array([scenario.ball.pos[0]])
    turn = rules.turn if rules.turn is not None else int(ball_x[0] < 0)
    game.referee.set_state(np.array([0]), turn=np.array([turn]), touched=np.array([rules.touched]),
                           last_team=np.array([rules.last_team]), ball_x=ball_x, in_serve=rules.serve)
    steps = round(scenario.time_limit * game.spec.physics.control_hz)
    hits = np.zeros(n, dtype=int)
    record = None
    for _ in range(steps):
        step = game.step(actions)
        hits += step.hits[0]
        if step.done[0]:
            record = step.records[0]
            break
    if record is None:
        touches = tuple(int(t) for t in game.referee.touches[0])
        record = EpisodeRecord(winner=None, reason=Reason.TIME_LIMIT, team=None, drone=None,
                               time_s=steps * game.spec.physics.control_dt, touches=touches)
    game.close()
    return ScenarioResult(record, hits.tolist())
