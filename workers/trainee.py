"""A skill under refinement as it runs in the live game (Stage III, `workers.stage3`): a
`SkillTrainee` samples the skill's actions for the candidate team's drones and records one
transition per step it ran, its reward the team's less c3 x KL to the skill's reference."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sim.spec import ROLES
from workers import checkpoint
from workers.config import PPOConfig
from workers.mappo import EventBatch, PendingTransitions
from workers.policy import SkillPolicy

TEAM = len(ROLES)


def gaussian_kl(mean: np.ndarray, std: np.ndarray, ref_mean: np.ndarray, ref_std: np.ndarray) -> np.ndarray:
    """KL(N(mean, std) || N(ref_mean, ref_std)) of diagonal Gaussians, summed over the last axis."""
    var, ref_var = std**2, ref_std**2
    return (np.log(ref_std / std) + (var + (mean - ref_mean) ** 2) / (2.0 * ref_var) - 0.5).sum(-1)


def trainee_state(policy: SkillPolicy, skill: str, key: str, ppo: PPOConfig, reference: str | Path) -> dict:
    """What a worker needs to run a skill under refinement: its network, and the reference's checkpoint."""
    return {"skill": skill, "key": key, "obs_dim": policy.obs_dim, "ppo": ppo.model_dump(),
            "weights": {k: v.detach().clone() for k, v in policy.state_dict().items()}, "reference": str(reference)}


def policy_from_state(state: Mapping[str, Any]) -> SkillPolicy:
    policy = SkillPolicy(state["obs_dim"], 4, PPOConfig.model_validate(state["ppo"]))
    policy.load_state_dict(state["weights"])
    return policy.eval()


@functools.lru_cache(maxsize=8)
def reference_policy(path: str, skill: str) -> SkillPolicy:
    """A refinement's KL reference, loaded (and its sha256 checked) once per process, not per collection."""
    policy, _, _ = checkpoint.load(path, skill=skill)
    return policy.eval()


class SkillTrainee:
    """A skill under refinement in the live game: an override of the candidate high level's
    network `key` (`workers.hierarchy.HighLevel.skills`) that samples its actions and records one
    transition per step it runs for a drone of the candidate team (streams: game x role)."""

    def __init__(self, state: Mapping[str, Any], batch: int, gamma: float, kl_coef: float, seed: int) -> None:
        self.policy = policy_from_state(state)
        self.reference = reference_policy(state["reference"], state["skill"])
        self.same_norm = all(torch.equal(a, b) for a, b in zip(self.policy.obs_norm.buffers(),
                                                                self.reference.obs_norm.buffers(), strict=True))
        self.kl_coef = kl_coef
        self.pending = PendingTransitions(batch * TEAM, gamma)
        self.penalty = np.zeros(batch * TEAM)
        self.generator = torch.Generator().manual_seed(seed)
        self.kl_sum, self.kl_count = 0.0, 0

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, games: np.ndarray, teams: np.ndarray, roles: np.ndarray) -> np.ndarray:
        raw = torch.as_tensor(obs, dtype=torch.float32)
        p, ref = self.policy, self.reference
        x = p.features(raw)  # the reference's own statistics (frozen), so its features too
        dist = p.distribution(x)
        action = dist.mean + dist.stddev * torch.randn(dist.mean.shape, generator=self.generator)
        logp = dist.log_prob(action).sum(-1).numpy()
        value = p.value_norm.denormalize(p.value(x).unsqueeze(-1)).squeeze(-1).numpy()
        ref_dist = ref.distribution(x if self.same_norm else ref.features(raw))
        kl = gaussian_kl(dist.mean.numpy().astype(np.float64), dist.stddev.numpy().astype(np.float64),
                         ref_dist.mean.numpy().astype(np.float64), ref_dist.stddev.numpy().astype(np.float64))
        streams = np.asarray(games) * TEAM + np.asarray(roles)
        self.pending.decide(streams, obs.astype(np.float32), action.numpy().astype(np.float64), logp,
                            value.astype(np.float64))
        self.penalty[streams] += self.kl_coef * kl
        self.kl_sum += float(kl.sum())
        self.kl_count += kl.size
        return action.numpy().astype(np.float64)

    def add_reward(self, team_reward: np.ndarray) -> None:
        """One control step passed: each stream's reward is its team's, less its KL penalty."""
        self.pending.add_reward(np.arange(self.penalty.size), np.repeat(team_reward, TEAM) - self.penalty)
        self.penalty[:] = 0.0

    def end_points(self, games: np.ndarray) -> None:
        self.pending.end_points((np.asarray(games)[:, None] * TEAM + np.arange(TEAM)).ravel())

    def cut(self) -> EventBatch:
        """The collection's transitions; a stream's open one bootstraps from its own value (the
        drone may not run the skill at the cut, so there is no observation of it to value)."""
        values = np.zeros(self.penalty.size)
        open_ = self.pending.open >= 0
        values[open_] = np.asarray(self.pending.batch.values)[self.pending.open[open_]]
        return self.pending.cut(values)

    def mean_kl(self) -> float | None:
        return self.kl_sum / self.kl_count if self.kl_count else None
