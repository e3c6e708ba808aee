"""Flat policies, matchups and PPO trajectories without Ray (the actors' own code)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sim.errors import UserError
from sim.game import VolleyballGame
from workers import flat
from workers.config import PPOConfig
from workers.learner import Learner, point_outcomes
from workers.ppo import Rollout
from workers.rallies import schedule
from workers.rollout import Rollouts

SMALL = PPOConfig(hidden=[32, 32], minibatches=2, epochs=1)


def state(seed: int) -> flat.PolicyState:
    return flat.state_of(flat.new_policy(seed, SMALL), SMALL)


def test_drone_obs_is_team_obs_plus_role_one_hot():
    game = VolleyballGame(3, seed=0, nthread=1)
    view = game.reset()
    obs = flat.drone_obs(view)
    team = game.high_level_obs(view)
    assert obs.shape == (3, 2, 3, 103)
    np.testing.assert_array_equal(obs[:, :, 1, :100], team)
    np.testing.assert_array_equal(obs[0, 1, :, 100:], np.eye(3))
    game.close()


def test_checkpoints_are_content_addressed_and_checked(tmp_path):
    s = state(1)
    path, sha = flat.save(s, tmp_path)
    again, sha_again = flat.save(s, tmp_path)
    assert (again, sha_again) == (path, sha) and path.name == f"{sha}.pt"
    assert path.parent == tmp_path / "flat" and len(list(path.parent.iterdir())) == 1
    loaded = flat.load(path, sha)
    for key, value in s["weights"].items():
        torch.testing.assert_close(loaded["weights"][key], value)
    with pytest.raises(UserError, match="sha256 differs"):
        flat.load(path, "0" * 64)
    other, _ = flat.save(state(2), tmp_path)
    assert other != path


def test_a_skill_checkpoint_is_not_a_flat_policy(tmp_path):
    from workers import checkpoint
    from workers.policy import SkillPolicy

    skill = tmp_path / "goto.pt"
    checkpoint.save(skill, SkillPolicy(26, 4, SMALL), "goto", {"ppo": SMALL.model_dump()}, 0, 0.0)
    with pytest.raises(UserError, match="not a flat policy"):
        flat.load(skill)


def test_schedule_halves_seats_and_serves():
    seats, a_serves = schedule(8)
    combos = {(int(s), bool(v)) for s, v in zip(seats, a_serves, strict=True)}
    assert combos == {(0, True), (0, False), (1, True), (1, False)}
    assert seats.sum() == 4 and a_serves.sum() == 4


def test_matchup_counts_every_episode_once_by_schedule_and_repeat_exactly():
    a, b = state(1), state(2)
    rollouts = Rollouts(6)
    out = rollouts.play([a], [1.0], [b], [1.0], 12, seed=5)
    assert out["wins"] + out["draws"] + out["losses"] == 12
    assert sum(out["fault_counts"].values()) == 12
    per_combo = {}
    for key, count in out["by_schedule"].items():
        combo = key.rsplit("_", 1)[0]
        per_combo[combo] = per_combo.get(combo, 0) + count
    assert per_combo == {"seat0_receive": 3, "seat0_serve": 3, "seat1_receive": 3, "seat1_serve": 3}
    again = Rollouts(4).play([a], [1.0], [b], [1.0], 12, seed=5)  # another batch size: other games
    repeat = rollouts.play([a], [1.0], [b], [1.0], 12, seed=5)
    assert {k: repeat[k] for k in ("wins", "draws", "losses", "fault_counts")} == \
        {k: out[k] for k in ("wins", "draws", "losses", "fault_counts")}
    assert again["wins"] + again["draws"] + again["losses"] == 12


def test_each_episode_draws_a_policy_per_side_from_its_distribution():
    a, b, c = state(1), state(2), state(3)
    only_c = Rollouts(4).play([a], [1.0], [b, c], [0.0, 1.0], 8, seed=0)
    assert only_c["a_picks"] == [8] and only_c["b_picks"] == [0, 8]
    mixed = Rollouts(4).play([a, b], [0.5, 0.5], [c], [1.0], 40, seed=0)
    assert sum(mixed["a_picks"]) == 40 and min(mixed["a_picks"]) >= 8  # binomial(40, 0.5) < 8: p < 1e-4


def test_learner_updates_from_collected_trajectories():
    learner = Learner()
    learner.reset(SMALL.model_dump(), seed=0)
    before = {k: v.clone() for k, v in learner.state()["weights"].items()}
    rollouts = Rollouts(4)
    first = rollouts.collect(learner.state(), [], [], 20, seed=0, reset=True)
    second = rollouts.collect(learner.state(), [state(9)], [1.0], 20, seed=1, reset=False)
    assert first.obs.shape == (20, 12, 103) and first.actions.shape == (20, 12, 4) and first.env_steps == 80
    # rewards are +-1 on every drone of a team at the end of a point, zero elsewhere
    assert set(np.unique(first.rewards)) <= {-1.0, 0.0, 1.0}
    assert np.all(first.rewards[first.dones == 0] == 0)
    stats = learner.update(first, second)
    assert stats["env_steps"] == 2 * 20 * 4 and stats["updates"] == 1
    after = learner.state()["weights"]
    assert not torch.equal(after["actor.0.weight"], before["actor.0.weight"])
    assert float(after["obs_norm.count"]) > float(before["obs_norm.count"]) + 400


def test_a_flat_updates_win_rate_counts_each_point_once_per_team_with_draws_as_half():
    # two games x three drones; game 0 wins at t=1 and draws at t=3, game 1 loses at t=2
    dones, rewards = np.zeros((4, 6)), np.zeros((4, 6))
    dones[1, :3], rewards[1, :3] = 1, 1.0
    dones[3, :3] = 1
    dones[2, 3:], rewards[2, 3:] = 1, -1.0
    shape = np.zeros((4, 6))
    rollout = Rollout(obs=np.zeros((4, 6, 1)), actions=np.zeros((4, 6, 4)), logp=shape, values=shape,
                      rewards=rewards, dones=dones)
    assert point_outcomes(rollout) == {"points": 3, "win_rate": (1 + 0.5) / 3}
    assert point_outcomes(Rollout(obs=np.zeros((4, 6, 1)), actions=np.zeros((4, 6, 4)), logp=shape, values=shape,
                                  rewards=shape, dones=shape)) == {"points": 0, "win_rate": None}
