"""Skill training configs: every bad value is a one-line error naming its key and what is accepted."""

from __future__ import annotations

import pytest

from sim.errors import UserError
from workers.config import load_config


@pytest.mark.parametrize(("text", "message"), [
    ("[ppo]\nactor_lr = inf\n", "ppo.actor_lr: Input should be a finite number"),
    ("[ppo]\naction_offset = nan\n", "ppo.action_offset: Input should be a finite number"),
    ("[rewards]\nanchor = nan\n", "rewards.anchor: Input should be a finite number"),
    ("checkpoint_every_s = inf\n", "checkpoint_every_s: Input should be a finite number"),
    ("[ppo]\nhidden = [-4]\n", "ppo.hidden.0: Input should be greater than or equal to 1"),
    ("[ppo]\nhidden = [1e8, 1e8]\n", "ppo.hidden.0: Input should be less than or equal to 4096"),
    ("[ppo]\nhidden = [8, 8, 8, 8, 8, 8, 8, 8, 8]\n", "ppo.hidden: List should have at most 8 items"),
    ("seed = -1\n", "seed: Input should be greater than or equal to 0"),
    ("envs = 99999999999999999999\n", "envs: "),
])
def test_a_bad_value_is_named_with_what_is_accepted(tmp_path, text, message):
    path = tmp_path / "skill.toml"
    path.write_text(text)
    with pytest.raises(UserError) as caught:
        load_config("serve", path)
    assert message in str(caught.value) and str(path) in str(caught.value)
    assert "\n" not in str(caught.value)


def test_a_huge_unknown_key_is_named_in_a_short_message(tmp_path):
    path = tmp_path / "skill.toml"
    path.write_text("k" * 10_000_000 + " = 1\n")
    with pytest.raises(UserError, match="kkkk.*unknown key") as caught:
        load_config("serve", path)
    assert len(str(caught.value)) < 300
