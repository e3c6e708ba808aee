"""Position tasks: Hover (one per preceding ball skill, chained after its hit) and GoTo."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from sim.observations import HOVER, position_obs
from sim.tasks.base import UPRIGHT, SkillTask, hover_reward


def heading_reward(state: np.ndarray) -> np.ndarray:
    """(N,) 1 for a drone facing the team's +x (the posts' heading), falling off with the yaw (rad)."""
    yaw = np.arctan2(state[:, 14], state[:, 13])
    return 1.0 / (1.0 + (yaw / 0.2) ** 2)


class PositionTask(SkillTask):
    """Hover and GoTo: hold or reach a position, upright and still (26-dim observation, docs/observations.md)."""

    obs_dim = HOVER
    scale: ClassVar[float] = 3.0
    success_radius: ClassVar[float] = 0.3
    judged_last_s: ClassVar[float] = 1.0  # success needs the drone there over this final window
    default_weights = {"hover": 1.0, "effort": 0.0, "heading": 0.0, "fault": -10.0}

    def setup(self) -> None:
        self.target = np.zeros((self.batch, 3))
        self.good_steps = np.zeros(self.batch, dtype=np.int64)
        self.faulted = np.zeros(self.batch, dtype=bool)

    def observe(self) -> np.ndarray:
        return position_obs(self.drone_state(), self.target)

    def judge(self, states, sensors):
        state = self.drone_state()
        distance = np.linalg.norm(self.target - state[:, :3], axis=1)
        up_z, spin_z = state[:, 18], state[:, 12]
        fault = self.drone_faults(states, sensors, self.trained)
        effort = self.sim.act()[:, 4 * self.trained : 4 * self.trained + 4].sum(axis=1)
        terms = {
            "hover": hover_reward(distance, up_z, spin_z, self.scale),
            "effort": np.exp(-effort),
            "heading": heading_reward(state),
            "fault": fault,
        }
        window = round(self.judged_last_s * self.spec.physics.control_hz)
        in_window = self.t > self.max_steps - window
        good = (distance < self.success_radius) & (up_z > UPRIGHT)
        self.good_steps = np.where(in_window & good, self.good_steps + 1, self.good_steps)
        self.faulted = fault
        success = ~fault & (self.t >= self.max_steps) & (self.good_steps >= window)
        return terms, fault, success

    def finish(self, worlds, success):
        distance = np.linalg.norm(self.target[worlds] - self.drone_state()[worlds, :3], axis=1)
        names = ["success" if s else ("drone_fault" if f else "off_target")
                 for s, f in zip(success, self.faulted[worlds], strict=True)]
        return distance, names

    def reset_worlds(self, worlds: np.ndarray) -> None:
        super().reset_worlds(worlds)
        self.good_steps[worlds] = 0


class GoTo(PositionTask):
    """Fly from anywhere in the own half to a random target; judged at 4 s (docs/numbers.md)."""

    name = "goto"
    episode_s = 4.0
    scale = 1.0
    success_radius = 0.2
    judged_last_s = 0.02  # one control step: "within 0.2 m of the target after 4 s"
    # heading: not in the paper. Between ball skills a drone waits under GoTo, and the ball skills
    # were trained from starts yawed at most 0.1 rad: a GoTo that let the yaw drift (measured in the
    # live game: -20 degrees at the attacker's post, -14 at the setter's) weakened every attack.
    default_weights = {"hover": 1.0, "effort": 0.1, "heading": 1.0, "fault": -10.0}
    REGION = ((1.0, -2.8, 0.8), (5.8, 2.8, 3.0))

    def start(self, worlds):
        count = worlds.size
        qpos, qvel, act = self.blank(count)
        self.noisy_drone(qpos, qvel, 0, self.uniform(*self.REGION, count), angle_noise=0.3, velocity_noise=1.0)
        self.target[worlds] = self.uniform(*self.REGION, count)
        return self.sim.make_states(qpos, qvel, act)


@dataclass(frozen=True)
class HoverAfter:
    """Declares one hover skill: the post and the ball skill whose hit it follows."""

    name: str
    preceding: str
    post: tuple[float, float, float]


class ChainedHover(PositionTask):
    """Hover at a post for 5 s after the preceding frozen skill's hit, started from a bank of
    states recorded at that hit. One subclass per preceding skill (see `hover_task`)."""

    declaration: ClassVar[HoverAfter]
    preceding_task: ClassVar[type[SkillTask]]

    def setup(self) -> None:
        super().setup()
        self.bank = self.record_bank(self.preceding_task)

    def start(self, worlds):
        rows = self.bank[self.rng.integers(0, len(self.bank), size=worlds.size)]
        self.target[worlds] = self.declaration.post
        return rows


def hover_task(declaration: HoverAfter, preceding_task: type[SkillTask]) -> type[ChainedHover]:
    return type(
        f"{declaration.name.title().replace('_', '')}Task",
        (ChainedHover,),
        {"name": declaration.name, "chained": (declaration.preceding, *preceding_task.chained),
         "declaration": declaration,
         "preceding_task": preceding_task, "teams": preceding_task.teams, "trained": preceding_task.trained,
         "held": tuple(d for d in range(len(preceding_task.teams)) if d != preceding_task.trained)},
    )
