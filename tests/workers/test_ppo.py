"""PPO pieces against hand-computed values, and PPO learning a tiny problem."""

import numpy as np
import pytest
import torch

from workers.config import PPOConfig
from workers.policy import RunningNorm, SkillPolicy
from workers.ppo import PPO, Rollout, gae


def test_gae_matches_a_hand_computation():
    rewards = np.array([[1.0], [0.0], [2.0]])
    values = np.array([[0.5], [1.0], [0.0]])
    dones = np.array([[0.0], [1.0], [0.0]])
    last = np.array([4.0])
    gamma, lam = 0.9, 0.8
    adv, ret = gae(rewards, values, dones, last, gamma, lam)
    d2 = 2.0 + 0.9 * 4.0 - 0.0  # t = 2 bootstraps from the last value
    d1 = 0.0 - 1.0  # t = 1 ends its episode
    d0 = 1.0 + 0.9 * 1.0 - 0.5
    a2, a1 = d2, d1
    a0 = d0 + gamma * lam * a1
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2])
    np.testing.assert_allclose(ret, adv + values)


def test_running_norm_matches_numpy_over_batches():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(300, 2))
    norm = RunningNorm(2, eps=1e-12)
    for chunk in np.split(data, [50, 170]):
        norm.update(torch.as_tensor(chunk))
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-9)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-9)
    x = torch.as_tensor(data[:3])
    np.testing.assert_allclose(norm.denormalize(norm.normalize(x)).numpy(), data[:3], rtol=1e-9)


class Reach:
    """Tiny problem: observe a random target in [-0.5, 0.5]^4, act, get -|a - target|^2, end."""

    obs_dim = 4

    def __init__(self, envs: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.envs = envs
        self.target = self.rng.uniform(-0.5, 0.5, size=(envs, 4))

    def step(self, action):
        reward = -((np.clip(action, -1, 1) - self.target) ** 2).sum(1)
        self.target = self.rng.uniform(-0.5, 0.5, size=(self.envs, 4))
        return self.target.copy(), reward


def test_ppo_learns_a_tiny_problem():
    torch.set_num_threads(1)  # small networks: more threads only fight over the cores
    torch.manual_seed(0)
    config = PPOConfig(hidden=[32, 32], rollout_steps=16, minibatches=4, epochs=4, actor_lr=3e-3, critic_lr=3e-3,
                       clip=0.2, action_offset=0.0, init_std=0.5, entropy=0.0)
    env = Reach(64, seed=0)
    policy = SkillPolicy(4, 4, config)
    ppo = PPO(policy, config, seed=0)
    obs = env.target.copy()
    first = last = None
    for _ in range(40):
        rollout = Rollout.empty(config.rollout_steps, env.envs, 4, 4)
        for t in range(config.rollout_steps):
            x, action, logp, value = policy.sample(obs)
            next_obs, reward = env.step(action)
            rollout.obs[t], rollout.actions[t], rollout.logp[t], rollout.values[t] = x, action, logp, value
            rollout.rewards[t], rollout.dones[t] = reward, 1.0
            obs = next_obs
        mean = float(rollout.rewards.mean())
        first = mean if first is None else first
        last = mean
        ppo.update(rollout, policy.values(obs))
    # a random policy around 0 with std 0.5 scores about -(4 * (0.25 + 1/12)) = -1.33
    assert first < -1.0
    assert last > -0.35, (first, last)
    greedy = policy.act(env.target, deterministic=True)[0]
    assert np.abs(greedy - env.target).mean() < 0.15


def test_value_normalisation_tracks_return_scale():
    config = PPOConfig(hidden=[16], rollout_steps=8, minibatches=2, epochs=1)
    policy = SkillPolicy(3, 4, config)
    ppo = PPO(policy, config)
    rollout = Rollout.empty(8, 4, 3, 4)
    rollout.rewards[:] = 100.0
    rollout.dones[:] = 1.0
    ppo.update(rollout, np.zeros(4))
    assert policy.value_norm.mean.item() == pytest.approx(100.0, rel=1e-3)


def _stale_case(shift: float):
    """A policy, samples of its own actions, and their log-probabilities under it minus `shift`
    (as if an earlier policy, less likely to take them by exp(-shift), had acted)."""
    torch.manual_seed(0)
    config = PPOConfig(hidden=[16], epochs=1, minibatches=1, max_grad_norm=1e9)
    policy = SkillPolicy(3, 2, config)
    features = torch.randn(64, 3)
    with torch.no_grad():
        actions = policy.distribution(features).sample()
        logp = policy.distribution(features).log_prob(actions).sum(-1)
    rng = np.random.default_rng(0)
    return (policy, config, features.numpy(), actions.numpy(), (logp - shift).numpy(), rng.normal(size=64),
            rng.normal(size=64))


def test_a_stale_update_clips_around_the_current_policy_and_weights_by_its_probability_ratio():
    """`stale`: the clip is around the policy being updated (the proximal one), each sample weighted
    by proximal / behaviour probability. When behaviour and proximal agree it is plain PPO, to the
    bit; when the behaviour policy was exp(-d) times less likely to act so, the surrogate's
    gradient is exp(d) times plain PPO's with the proximal policy as the old one (the actor's
    weights feel only the surrogate)."""
    import copy

    policy, config, features, actions, logp, adv, ret = _stale_case(0.0)
    twin = copy.deepcopy(policy)
    plain = PPO(policy, config, seed=1).update_samples(features, actions, logp, adv, ret)
    stale = PPO(twin, config, seed=1).update_samples(features, actions, logp, adv, ret, stale=True)
    assert stale == plain
    assert all(torch.equal(a, b) for a, b in zip(policy.state_dict().values(), twin.state_dict().values(), strict=True))

    d = 0.3
    policy, config, features, actions, behaviour, adv, ret = _stale_case(d)
    proximal = behaviour + d
    twin = copy.deepcopy(policy)
    plain = PPO(twin, config, seed=1).update_samples(features, actions, proximal, adv, ret)
    stale = PPO(policy, config, seed=1).update_samples(features, actions, behaviour, adv, ret, stale=True)
    assert stale["clip_frac"] == plain["clip_frac"] == 0.0  # the first step: ratio 1 around the proximal policy
    for mine, theirs in zip(policy.actor.parameters(), twin.actor.parameters(), strict=True):
        assert torch.allclose(mine.grad, np.exp(d) * theirs.grad, rtol=1e-4, atol=1e-9)
    assert max(float(g.grad.abs().max()) for g in twin.actor.parameters()) > 1e-4  # a gradient to compare
