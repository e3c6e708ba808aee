"""Checkpoints: round trip, and refusal of a wrong skill, shape or corrupted file."""

import json

import numpy as np
import pytest
import torch

from sim.errors import UserError
from workers import checkpoint
from workers.config import PPOConfig, default_config
from workers.policy import SkillPolicy


def _policy(obs_dim=26):
    torch.manual_seed(1)
    return SkillPolicy(obs_dim, 4, PPOConfig())


def test_round_trip_keeps_weights_and_manifest(tmp_path):
    policy = _policy()
    policy.obs_norm.update(torch.randn(10, 26))
    path = tmp_path / "goto.pt"
    manifest = checkpoint.save(path, policy, "goto", default_config("goto").model_dump(), steps=123,
                               wall_time_s=4.5, trainer={"optimizer": {}, "updates": 2})
    loaded, read, trainer = checkpoint.load(path, skill="goto")
    assert read == manifest and read["steps"] == 123 and trainer["updates"] == 2
    obs = np.random.default_rng(0).normal(size=(5, 26))
    np.testing.assert_array_equal(policy.act(obs, True)[0], loaded.act(obs, True)[0])


def test_a_checkpoint_of_another_skill_is_refused(tmp_path):
    path = tmp_path / "goto.pt"
    checkpoint.save(path, _policy(), "goto", {}, 1, 1.0)
    with pytest.raises(UserError, match="skill 'goto', not 'serve'"):
        checkpoint.load(path, skill="serve")


def test_a_wrong_layout_is_refused(tmp_path):
    path = tmp_path / "serve.pt"
    checkpoint.save(path, _policy(obs_dim=26), "serve", {}, 1, 1.0)  # serve needs 37
    with pytest.raises(UserError, match="obs 26.*needs obs 37"):
        checkpoint.load(path)


def test_tampered_weights_are_refused(tmp_path):
    path = tmp_path / "goto.pt"
    checkpoint.save(path, _policy(), "goto", {}, 1, 1.0)
    payload = torch.load(path, weights_only=True)
    payload["weights"]["log_std"] += 1.0
    torch.save(payload, path)
    with pytest.raises(UserError, match="sha256"):
        checkpoint.load(path)


def test_not_a_checkpoint_is_a_clear_error(tmp_path):
    path = tmp_path / "junk.pt"
    path.write_text(json.dumps({"hello": 1}))
    with pytest.raises(UserError, match="not an hcsp skill checkpoint"):
        checkpoint.load(path)
    with pytest.raises(UserError, match="not found"):
        checkpoint.load(tmp_path / "missing.pt")
