"""One 3v3 game as a PettingZoo `ParallelEnv` with six agents, `drone0` ... `drone5`.

Actions: PRT, four numbers in [-1, 1] per drone. Observation per agent (103): its team's
100-dim high-level observation (layout in `sim.observations`, in the team's own frame), then a
one-hot of the agent's role [FirstPass, SecPass, Att]. Rewards: +1 to each drone of the team
that wins the point, -1 to each of the team that loses, 0 for a draw and on every other step.
An episode is one point: it terminates when the point ends (truncates at the 15 s limit).
"""

from __future__ import annotations

import functools

import numpy as np

from sim.extras import require
from sim.game import GameOptions, VolleyballGame
from sim.observations import HIGH_LEVEL, high_level_obs
from sim.referee import Reason
from sim.spec import N_DRONES, ROLES

gymnasium = require("gymnasium", "sim.pettingzoo_env (the game as a PettingZoo env)")
ParallelEnv = require("pettingzoo", "sim.pettingzoo_env (the game as a PettingZoo env)").ParallelEnv

OBS_DIM = HIGH_LEVEL + len(ROLES)


class VolleyballParallelEnv(ParallelEnv):
    metadata = {"name": "hcsp_volleyball_3v3_v0", "render_modes": []}

    def __init__(self, options: GameOptions | None = None) -> None:
        self.possible_agents = [f"drone{i}" for i in range(N_DRONES)]
        self.agents: list[str] = []
        self._options = options
        self._game: VolleyballGame | None = None
        self._obs_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)
        self._act_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)

    @functools.cache  # noqa: B019 - spaces must be the same object every call
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._act_space

    def _observations(self, view) -> dict[str, np.ndarray]:
        team_obs = high_level_obs(view)[0]  # (2, 100)
        half = N_DRONES // 2
        out = {}
        for i, agent in enumerate(self.possible_agents):
            team, role = divmod(i, half)
            role_hot = np.zeros(len(ROLES))
            role_hot[role] = 1.0
            out[agent] = np.concatenate([team_obs[team], role_hot]).astype(np.float32)
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        if self._game is not None:
            self._game.close()
        self._game = VolleyballGame(1, seed=0 if seed is None else seed, nthread=1, options=self._options,
                                    auto_reset=False)
        view = self._game.reset(seed)
        self.agents = list(self.possible_agents)
        return self._observations(view), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        if self._game is None or not self.agents:
            raise RuntimeError("call reset() before step(), and again after the point ended")
        batch = np.zeros((1, N_DRONES, 4))
        for i, agent in enumerate(self.possible_agents):
            if agent in actions:
                batch[0, i] = actions[agent]
        step = self._game.step(batch)
        obs = self._observations(step.view)
        rewards = {a: 0.0 for a in self.agents}
        done = bool(step.done[0])
        truncated = False
        infos = {a: {} for a in self.agents}
        if done:
            record = step.records[0]
            truncated = record.reason == Reason.TIME_LIMIT
            if record.winner is not None:
                for i, agent in enumerate(self.possible_agents):
                    rewards[agent] = 1.0 if i // (N_DRONES // 2) == record.winner else -1.0
            infos = {a: {"record": record.as_dict()} for a in self.agents}
        terminations = {a: done and not truncated for a in self.agents}
        truncations = {a: truncated for a in self.agents}
        if done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def close(self) -> None:
        if self._game is not None:
            self._game.close()
            self._game = None
