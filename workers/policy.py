"""Skill policies: a Gaussian MLP actor and an MLP critic, with observation and value normalisers.

Hidden sizes [256, 128, 128] with LayerNorm and ELU, as the reference has them. The actor's
mean gets `action_offset` added (the PRT hover action), so an untrained policy hovers.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from workers.config import PPOConfig


class RunningNorm(nn.Module):
    """Running mean and variance (parallel Welford), saved with the weights."""

    def __init__(self, shape: int, eps: float = 1e-4) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(eps, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.shape[0]).to(torch.float64)
        batch_mean, batch_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        self.var = (self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + 1e-8))

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sqrt(self.var.to(x.dtype) + 1e-8) + self.mean.to(x.dtype)


def mlp(inputs: int, hidden: list[int], outputs: int, layer_norm: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    last = inputs
    for width in hidden:
        layers.append(nn.Linear(last, width))
        if layer_norm:
            layers.append(nn.LayerNorm(width))
        layers.append(nn.ELU())
        last = width
    layers.append(nn.Linear(last, outputs))
    return nn.Sequential(*layers)


class SkillPolicy(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, config: PPOConfig) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.obs_clip = config.obs_clip
        self.action_offset = config.action_offset
        self.actor = mlp(obs_dim, config.hidden, act_dim, config.layer_norm)
        self.critic = mlp(obs_dim, config.hidden, 1, config.layer_norm)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(np.log(config.init_std))))
        self.obs_norm = RunningNorm(obs_dim)
        self.value_norm = RunningNorm(1)
        with torch.no_grad():  # small initial mean: start near the hover action
            self.actor[-1].weight.mul_(0.01)
            self.actor[-1].bias.zero_()

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.obs_norm.normalize(obs).clamp(-self.obs_clip, self.obs_clip)

    def distribution(self, x: torch.Tensor) -> torch.distributions.Normal:
        mean = self.actor(x) + self.action_offset
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised value of normalised features."""
        return self.critic(x).squeeze(-1)

    @torch.no_grad()
    def sample(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For training: features (N, d) as float32, sampled actions (N, a), log-probs and values
        (denormalised), then the observation statistics take in this batch."""
        raw = torch.as_tensor(obs, dtype=torch.float32)
        x = self.features(raw)
        dist = self.distribution(x)
        action = dist.sample()
        logp = dist.log_prob(action).sum(-1)
        value = self.value_norm.denormalize(self.value(x).unsqueeze(-1)).squeeze(-1)
        self.obs_norm.update(raw)
        return x.numpy(), action.numpy().astype(np.float64), logp.numpy(), value.numpy().astype(np.float64)

    @torch.no_grad()
    def values(self, obs: np.ndarray) -> np.ndarray:
        x = self.features(torch.as_tensor(obs, dtype=torch.float32))
        return self.value_norm.denormalize(self.value(x).unsqueeze(-1)).squeeze(-1).numpy().astype(np.float64)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Actions (N, a), their log-probabilities (N,) and denormalised values (N,) for obs (N, d)."""
        x = self.features(torch.as_tensor(obs, dtype=torch.float32))
        dist = self.distribution(x)
        action = dist.mean if deterministic else dist.sample()
        logp = dist.log_prob(action).sum(-1)
        value = self.value_norm.denormalize(self.value(x).unsqueeze(-1)).squeeze(-1)
        return action.numpy().astype(np.float64), logp.numpy(), value.numpy().astype(np.float64)

    def frozen(self) -> FrozenSkill:
        return FrozenSkill(self)


class FrozenSkill:
    """A trained skill as a plain callable obs (N, d) -> deterministic actions (N, 4).

    Only the actor runs (no critic, no log-probabilities), in inference mode, with the
    normaliser's statistics cast once: the same float32 operations as `SkillPolicy.act`'s mean,
    so the actions are the same, at less cost per call (the live game calls it every step)."""

    def __init__(self, policy: SkillPolicy) -> None:
        self.policy = policy.eval()
        norm = policy.obs_norm
        self.mean = norm.mean.to(torch.float32)
        self.std = torch.sqrt(norm.var.to(torch.float32) + 1e-8)
        self.clip = policy.obs_clip
        self.offset = policy.action_offset

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
            x = ((x - self.mean) / self.std).clamp(-self.clip, self.clip)
            return (self.policy.actor(x) + self.offset).numpy().astype(np.float64)
