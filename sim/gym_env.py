"""Each Stage I task as a Gymnasium env of one world (PRT actions, the task's observation)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from sim.extras import require
from sim.tasks import Policy, task_class

gymnasium = require("gymnasium", "sim.gym_env (each skill as a Gymnasium env)")


class SkillEnv(gymnasium.Env):
    metadata = {"render_modes": []}

    def __init__(self, skill: str, partners: Mapping[str, Policy] | None = None,
                 weights: Mapping[str, float] | None = None) -> None:
        self.task = task_class(skill)(1, seed=0, nthread=1, weights=weights, partners=partners, bank_size=64)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=(self.task.obs_dim,), dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.task.rng = np.random.default_rng(seed)
        return self.task.reset()[0].astype(np.float32), {}

    def step(self, action):
        step = self.task.step(np.asarray(action, dtype=np.float64)[None])
        done, timeout = bool(step.done[0]), bool(step.timeout[0])
        info = {"success": bool(step.success[0])} if done else {}
        return (step.final_obs[0].astype(np.float32), float(step.reward[0]), done and not timeout, timeout, info)

    def close(self) -> None:
        self.task.close()
