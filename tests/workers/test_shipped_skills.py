"""The shipped skill checkpoints: they load, keep their chain, and still succeed as recorded."""

import pytest

from workers import checkpoint
from workers.skills import evaluate_skill

MANIFEST = checkpoint.shipped_manifest()["skills"]
REQUIRED = ("goto", "serve", "serve_hover")


def test_the_stage_one_skills_of_issue_5_are_shipped():
    assert set(REQUIRED) <= set(MANIFEST)
    for name in REQUIRED:
        entry = MANIFEST[name]
        assert entry["eval_episodes"] == 500
        assert checkpoint.file_sha256(checkpoint.REPO / entry["checkpoint"]) == entry["sha256"]


@pytest.mark.parametrize("name", sorted(MANIFEST))
def test_shipped_chains_name_the_shipped_partners(name):
    for partner in MANIFEST[name]["chained_with"]:
        assert partner["sha256"] == MANIFEST[partner["skill"]]["sha256"], (name, partner["skill"])


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MANIFEST))
def test_shipped_checkpoint_reaches_nine_tenths_of_its_recorded_success(name):
    entry = MANIFEST[name]
    result = evaluate_skill(name, checkpoint.REPO / entry["checkpoint"], episodes=50, seed=12345)
    assert result["success_rate"] >= 0.9 * entry["success_rate"], result
