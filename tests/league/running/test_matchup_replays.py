"""A league matchup's replays carry the run's config as an MCAP attachment (config.toml) that
reads back to the same config, with no absolute location in it."""

from __future__ import annotations

import tomllib
import uuid
from pathlib import Path

from mcap.reader import make_reader

from league.running.config import parse_config
from league.running.replays import matchup_replay
from workers import flat
from workers.config import PPOConfig
from workers.rollout import Rollouts


def test_a_league_matchup_replay_carries_the_runs_config(tmp_path):
    config = parse_config({
        "run": {"name": f"replays-{uuid.uuid4().hex[:6]}", "seed": 3},
        "population": {"name": "flat", "size": 2},
        "train": {"ppo": {"hidden": [8], "actor_lr": 1e-4}},
        "evaluation": {"episodes": 4, "seeds": 1, "budget_episodes": 100},
        "replays": {"all_evaluation_episodes": True},
    }, "test")
    config.run.artifacts = str(tmp_path / "artifacts")  # absolute, outside the repository
    replay = matchup_replay(config, tmp_path / "artifacts", job_id=12, a=1, b=2)
    assert replay["rate"] == 1.0 and replay["metadata"] == {"run": config.run.name, "job": 12, "policies": "1 vs 2"}
    small = PPOConfig(hidden=[8])
    side = [flat.state_of(flat.new_policy(0, small), small)]
    out = Rollouts(2).play(side, [1.0], side, [1.0], 2, 0, replay)
    assert len(out["replays"]) == 2
    for logged in out["replays"]:
        path = Path(logged["path"])
        assert path.parent == tmp_path / "artifacts" / "replays" / "job12"
        with path.open("rb") as f:
            attachments = {a.name: a for a in make_reader(f).iter_attachments()}
        assert list(attachments) == ["config.toml"] and attachments["config.toml"].media_type == "application/toml"
        text = attachments["config.toml"].data.decode()
        assert str(tmp_path) not in text  # a served file tells no client how this machine's disk is laid out
        again = parse_config(tomllib.loads(text), str(path))
        assert again.run.artifacts == "artifacts" and again.model_copy(update={"run": config.run}) == config
