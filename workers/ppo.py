"""PPO as a straight line: collect a rollout, compute GAE, update in minibatches for a few epochs.

Shapes: T = rollout steps, B = environments, d = observation size, a = action size.
Value normalisation: the critic predicts returns normalised by the running statistics of the
return targets; GAE works in real units (values denormalised), the loss in normalised units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from workers.config import PPOConfig
from workers.policy import SkillPolicy


def gae(rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, last_value: np.ndarray,
        gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Advantages and returns (T, B) from rewards, values, dones (T, B) and the value after the
    last step (B,). dones[t] means the episode ended at step t (no bootstrap across it)."""
    steps = rewards.shape[0]
    advantages = np.zeros_like(rewards)
    running = np.zeros_like(last_value)
    for t in reversed(range(steps)):
        next_value = last_value if t == steps - 1 else values[t + 1]
        alive = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_value * alive - values[t]
        running = delta + gamma * lam * alive * running
        advantages[t] = running
    return advantages, advantages + values


@dataclass
class Rollout:
    """The trajectory PPO learns from, as a skill's trainer fills it and a RolloutWorker returns it
    (`workers.rollout.Rollouts.collect`); learners take it as it is."""

    obs: np.ndarray  # (T, B, d): normalised features, as the policy saw them when it acted
    actions: np.ndarray  # (T, B, a)
    logp: np.ndarray  # (T, B)
    values: np.ndarray  # (T, B)
    rewards: np.ndarray  # (T, B)
    dones: np.ndarray  # (T, B)
    last_value: np.ndarray | None = None  # (B,): the value after the last step
    raw_obs: np.ndarray | None = None  # (T, B, d): the observations before normalisation (for the statistics)
    env_steps: int = 0  # environment steps (games x control steps) it took
    episodes: int = 0
    wall_s: float = 0.0

    @classmethod
    def concat(cls, parts: list[Rollout]) -> Rollout:
        """Rollouts of the same length joined along the environment axis (several workers' games)."""
        def join(name: str):
            arrays = [getattr(p, name) for p in parts]
            return None if any(a is None for a in arrays) else np.concatenate(arrays, axis=1 if arrays[0].ndim > 1
                                                                                    else 0)

        return cls(*(join(n) for n in ("obs", "actions", "logp", "values", "rewards", "dones", "last_value",
                                        "raw_obs")),
                   env_steps=sum(p.env_steps for p in parts), episodes=sum(p.episodes for p in parts),
                   wall_s=max(p.wall_s for p in parts))

    @classmethod
    def empty(cls, steps: int, envs: int, obs_dim: int, act_dim: int) -> Rollout:
        z = np.zeros
        return cls(z((steps, envs, obs_dim), np.float32), z((steps, envs, act_dim)), z((steps, envs)),
                   z((steps, envs)), z((steps, envs)), z((steps, envs)))


class PPO:
    def __init__(self, policy: SkillPolicy, config: PPOConfig, seed: int = 0) -> None:
        self.policy, self.config = policy, config
        self.generator = torch.Generator().manual_seed(seed)
        actor_params = list(policy.actor.parameters()) + [policy.log_std]
        self.optimizer = torch.optim.Adam(
            [{"params": actor_params, "lr": config.actor_lr},
             {"params": policy.critic.parameters(), "lr": config.critic_lr}],
            eps=1e-5,
        )

    def update(self, rollout: Rollout, last_value: np.ndarray | None = None, stale: bool = False) -> dict[str, float]:
        """One update from a rollout (bootstrapped from `last_value`, by default the rollout's own).
        `stale`: the rollout was collected by an earlier policy than this one (the overlapped loop)."""
        c = self.config
        last_value = rollout.last_value if last_value is None else last_value
        adv, returns = gae(rollout.rewards, rollout.values, rollout.dones, last_value, c.gamma, c.gae_lambda)
        return self.update_samples(rollout.obs.reshape(-1, rollout.obs.shape[-1]),
                                   rollout.actions.reshape(-1, rollout.actions.shape[-1]), rollout.logp.reshape(-1),
                                   adv.reshape(-1), returns.reshape(-1), stale=stale)

    def update_samples(self, features: np.ndarray, actions: np.ndarray, logp: np.ndarray, advantages: np.ndarray,
                       returns: np.ndarray, stale: bool = False) -> dict[str, float]:
        """The PPO epochs over samples (N, ...): normalised features as the policy saw them, the
        actions taken, their log-probabilities then, advantages and returns (real units).

        `stale`: the samples came from an earlier policy than the one updated (one update behind,
        in the overlapped loop). Then the clip is taken around the policy as it is now (the
        proximal policy) and each sample is weighted by proximal / behaviour probability: PPO with
        a decoupled behaviour policy (Hilton et al., 2021), which is plain PPO when the two agree."""
        c, policy = self.config, self.policy
        features = torch.as_tensor(features, dtype=torch.float32)
        actions = torch.as_tensor(actions, dtype=torch.float32)
        old_logp = torch.as_tensor(logp, dtype=torch.float32)
        weights = None
        if stale:
            with torch.no_grad():
                proximal = policy.distribution(features).log_prob(actions).sum(-1)
            weights, old_logp = torch.exp(proximal - old_logp), proximal
        adv_t, target = normalised(policy, advantages, returns)

        def evaluate(idx: torch.Tensor):
            x = features[idx]
            dist = policy.distribution(x)
            value_loss = 0.5 * (policy.value(x) - target[idx]).pow(2).mean()
            return dist.log_prob(actions[idx]).sum(-1), value_loss, dist.entropy().sum(-1).mean()

        return clipped_epochs(policy, self.optimizer, c, self.generator, features.shape[0], old_logp, adv_t, evaluate,
                              weights)


def normalised(policy: torch.nn.Module, advantages: np.ndarray, returns: np.ndarray
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages standardised over the batch, and value targets: the returns normalised by the
    policy's running return statistics (`value_norm`, updated with these returns first)."""
    adv = torch.as_tensor(advantages, dtype=torch.float32)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    returns_t = torch.as_tensor(returns, dtype=torch.float64).reshape(-1, 1)
    policy.value_norm.update(returns_t)
    return adv, policy.value_norm.normalize(returns_t).squeeze(-1).to(torch.float32)


def clipped_epochs(policy: torch.nn.Module, optimizer: torch.optim.Optimizer, c, generator: torch.Generator, n: int,
                   old_logp: torch.Tensor, advantages: torch.Tensor, evaluate,
                   weights: torch.Tensor | None = None) -> dict[str, float]:
    """PPO's update loop, for skills and high levels alike: `c.epochs` passes over `c.minibatches`
    shuffled minibatches of the n samples; `evaluate(idx)` gives a minibatch's new log-probabilities,
    value loss and mean entropy. Loss: clipped surrogate (each sample's term times `weights`, when
    given) + c.value_coef x value - c.entropy x entropy, gradients clipped to c.max_grad_norm.
    Returns the mean statistics."""
    size = max(1, n // c.minibatches)
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_frac": 0.0}
    count = 0
    for _ in range(c.epochs):
        order = torch.randperm(n, generator=generator)
        for start in range(0, n - size + 1, size):
            idx = order[start : start + size]
            logp, value_loss, entropy = evaluate(idx)
            ratio = torch.exp(logp - old_logp[idx])
            a = advantages[idx]
            surrogate = torch.min(ratio * a, ratio.clamp(1 - c.clip, 1 + c.clip) * a)
            policy_loss = -(surrogate if weights is None else weights[idx] * surrogate).mean()
            loss = policy_loss + c.value_coef * value_loss - c.entropy * entropy
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), c.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                stats["policy_loss"] += float(policy_loss)
                stats["value_loss"] += float(value_loss)
                stats["entropy"] += float(entropy)
                stats["approx_kl"] += float(((ratio - 1) - torch.log(ratio)).mean())
                stats["clip_frac"] += float(((ratio - 1).abs() > c.clip).float().mean())
            count += 1
    return {k: v / max(count, 1) for k, v in stats.items()}
